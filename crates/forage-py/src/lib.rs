//! beaconforage._core: the Python face of forage-sim, of forage-hil (beacons on the network) and of forage-mote's UDP
//! host. Thin by design: convert arguments, call the engine, convert back. The API is documented once, in `_core.pyi`.

use std::net::{IpAddr, SocketAddr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use forage_hil::{BeaconsOnNetwork, NetworkError, NetworkOptions, NetworkStats};
use forage_mote::codec::{Auth, KEY_LEN};
use forage_mote::epoch::next_epoch;
use forage_mote::host::{Host, HostConfig, ALL_COAP_NODES};
use forage_mote::campaign::{self, CampaignConfig, CampaignReport};
use forage_mote::radio::Faults;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use serde::Serialize;

use forage_sim::{columns, window_columns, Scenario, SetupError};

/// How long a call into the simulation runs before it looks for a signal (Ctrl-C, SIGTERM).
const SIGNAL_CHECK: Duration = Duration::from_millis(50);

/// One run of a scenario with a seed.
#[pyclass(module = "beaconforage._core")]
struct Simulation {
    inner: forage_sim::Simulation,
    /// The motes and radio when the beacons are on the network.
    network: Option<Arc<BeaconsOnNetwork>>,
}

#[pymethods]
impl Simulation {
    #[new]
    #[pyo3(signature = (scenario, seed, network=None))]
    fn new(scenario: &Bound<'_, PyDict>, seed: u64, network: Option<&Bound<'_, PyDict>>) -> Result<Self, Error> {
        let scenario = scenario_of(scenario)?;
        let Some(network) = network else {
            let inner = unwound(|| forage_sim::Simulation::new(&scenario, seed))??;
            return Ok(Simulation { inner, network: None });
        };
        let options: NetworkOptions = pythonize::depythonize(network)
            .map_err(|e| Error::Invalid(format!("network options do not match the core's: {e}")))?;
        options.faults.checked().map_err(Error::Invalid)?;
        let (inner, network) = unwound(|| forage_hil::simulation(&scenario, seed, &options))??;
        Ok(Simulation { inner, network: Some(network) })
    }

    /// What went over the network, when the beacons are on it.
    fn network_stats<'py>(&self, py: Python<'py>) -> Result<Option<Bound<'py, PyAny>>, Error> {
        /// The figures, with how many motes carried them.
        #[derive(Serialize)]
        struct Figures {
            motes: usize,
            #[serde(flatten)]
            stats: NetworkStats,
        }
        let Some(network) = &self.network else { return Ok(None) };
        Ok(Some(python_of(py, &Figures { motes: network.addresses().len(), stats: network.stats() })?))
    }

    /// What went over the beacons' radio in process so far: robots' calls, motes' broadcasts.
    fn radio_stats<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyAny>, Error> {
        python_of(py, &self.inner.world().radio)
    }

    /// Run up to `steps` more steps, without the GIL, taking it back every
    /// `SIGNAL_CHECK` of wall time so that Ctrl-C stops a run of any length at once.
    fn advance(&mut self, py: Python<'_>, steps: u64) -> Result<(), Error> {
        let inner = &mut self.inner;
        let mut left = steps.min(inner.total_steps() - inner.step_count());
        while left > 0 {
            left = py.detach(|| unwound(|| {
                let started = Instant::now();
                while left > 0 {
                    inner.step();
                    left -= 1;
                    // The clock is read every 32 steps: a step of one robot costs less than it.
                    if left % 32 == 0 && started.elapsed() >= SIGNAL_CHECK {
                        break;
                    }
                }
                left
            }))?;
            py.check_signals()?;
        }
        Ok(())
    }

    /// The state digest (`forage_sim::Simulation::state_digest`), as 64 hex digits.
    fn state_digest(&self) -> String {
        self.inner.state_digest().iter().map(|byte| format!("{byte:02x}")).collect()
    }

    /// From now on, run under `scenario` (`forage_sim::Simulation::amend`).
    fn amend(&mut self, scenario: &Bound<'_, PyDict>) -> Result<(), Error> {
        if self.network.is_some() {
            return Err(Error::Invalid("a run with its beacons on the network cannot be forked".into()));
        }
        let scenario = scenario_of(scenario)?;
        Ok(self.inner.amend(&scenario)?)
    }

    #[getter]
    fn step(&self) -> u64 {
        self.inner.step_count()
    }

    #[getter]
    fn total_steps(&self) -> u64 {
        self.inner.total_steps()
    }

    #[getter]
    fn finished(&self) -> bool {
        self.inner.finished()
    }

    /// The stage a view draws on: field size, robot radius, beacon range, the landmarks.
    fn layout<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyAny>, Error> {
        python_of(py, &self.inner.world().layout())
    }

    /// The world now, column by column: `robots` and `beacons` map a field to a list.
    fn snapshot<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyAny>, Error> {
        python_of(py, &self.inner.world().snapshot())
    }

    /// The measurement series as columns, in `MEASUREMENT_COLUMNS` order.
    fn measurements<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let rows: Vec<Vec<u64>> = self.inner.measurements().iter().map(|row| row.values()).collect();
        let table = PyDict::new(py);
        for (k, name) in columns().into_iter().enumerate() {
            table.set_item(name, rows.iter().map(|row| row[k]).collect::<Vec<_>>())?;
        }
        Ok(table)
    }
}

/// Every error of the engine, as the Python exception it becomes (in one place: `From<Error>
/// for PyErr`).
#[derive(Debug)]
enum Error {
    /// A value Python handed over that the engine refuses (one that passed Python's
    /// validation but not the engine's set-up): ValueError.
    Invalid(String),
    /// A socket, thread or file that could not be had: OSError.
    Os(std::io::Error),
    /// A bug of the simulator (a panic, a value it cannot hand back): RuntimeError.
    Bug(String),
    /// Python's own (a signal's KeyboardInterrupt, a callback's exception), as raised.
    Python(PyErr),
}

impl From<Error> for PyErr {
    fn from(error: Error) -> PyErr {
        match error {
            Error::Invalid(message) => PyValueError::new_err(message),
            Error::Os(error) => PyOSError::new_err(error.to_string()),
            Error::Bug(message) => PyRuntimeError::new_err(message),
            Error::Python(error) => error,
        }
    }
}

impl From<SetupError> for Error {
    fn from(error: SetupError) -> Error {
        Error::Invalid(error.0)
    }
}

impl From<NetworkError> for Error {
    fn from(error: NetworkError) -> Error {
        match error {
            NetworkError::Io(error) => Error::Os(error),
            other => Error::Invalid(other.to_string()),
        }
    }
}

impl From<std::io::Error> for Error {
    fn from(error: std::io::Error) -> Error {
        Error::Os(error)
    }
}

impl From<PyErr> for Error {
    fn from(error: PyErr) -> Error {
        Error::Python(error)
    }
}

/// A scenario dict (`Scenario.to_core()`) as the core's type.
fn scenario_of(scenario: &Bound<'_, PyDict>) -> Result<Scenario, Error> {
    pythonize::depythonize(scenario).map_err(|e| Error::Invalid(format!("scenario does not match the core's schema: {e}")))
}

/// A value of the engine, serialized as Python objects (dicts, lists, numbers).
fn python_of<'py>(py: Python<'py>, value: &impl Serialize) -> Result<Bound<'py, PyAny>, Error> {
    pythonize::pythonize(py, value).map_err(|e| Error::Bug(e.to_string()))
}

/// Why a run under `in_force` at step `at` cannot go on under `fork`, or None
/// (`forage_sim::scenario::fork_refusal`).
#[pyfunction]
fn fork_refusal(in_force: &Bound<'_, PyDict>, fork: &Bound<'_, PyDict>, at: u64) -> Result<Option<String>, Error> {
    Ok(forage_sim::scenario::fork_refusal(&scenario_of(in_force)?, &scenario_of(fork)?, at))
}

/// `work()`, with a Rust panic turned into a Python RuntimeError (an `Exception`, which a
/// notebook or a sweep catches, unlike PyO3's PanicException): a panic is a bug of the
/// simulator, never of the input, which Python validated.
fn unwound<T>(work: impl FnOnce() -> T) -> Result<T, Error> {
    let outer = CATCHING.with(|catching| catching.replace(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
    CATCHING.with(|catching| catching.set(outer));
    result.map_err(|_| {
        let what = PANIC.with(|last| last.take()).unwrap_or_else(|| "a panic".into());
        Error::Bug(format!("the simulator failed ({what}); this is a bug, please report it with the scenario and seed"))
    })
}

thread_local! {
    /// Whether this thread runs inside `unwound`, which reports its panics itself.
    static CATCHING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    /// The last panic's message and place, for `unwound` to report.
    static PANIC: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

/// Panics inside `unwound` become Python exceptions, which carry the message: the hook
/// keeps it, with where it happened, instead of printing it to the user's terminal.
/// Panics anywhere else (a mote's thread) are printed as before.
fn keep_panic_messages() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !CATCHING.with(|catching| catching.get()) {
            return previous(info);
        }
        let message = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".into());
        let place = info.location().map(|l| format!(" at {}:{}", l.file(), l.line())).unwrap_or_default();
        PANIC.with(|last| *last.borrow_mut() = Some(format!("{message}{place}")));
    }));
}

fn swarm_key(key: &[u8]) -> Result<[u8; KEY_LEN], Error> {
    key.try_into().map_err(|_| Error::Invalid(format!("a swarm key is {KEY_LEN} bytes, not {}", key.len())))
}

/// Serve `count` virtual motes on consecutive UDP ports from `bind` (a port of 0: free
/// ports) and on the IPv4 multicast `group` (None: none), call `ready` with their
/// addresses, the group's and the epoch, and serve until `seconds` pass (None: forever)
/// or a signal raises (Ctrl-C), without the GIL between signal checks.
#[pyfunction]
#[pyo3(signature = (count, bind, ready, seconds=None, tick_ms=None, key=None, open_reads=true, group=None, state=None))]
#[allow(clippy::too_many_arguments)] // the keyword arguments of one Python function
fn serve_motes(
    py: Python<'_>,
    count: u32,
    bind: (IpAddr, u16),
    ready: &Bound<'_, PyAny>,
    seconds: Option<f64>,
    tick_ms: Option<u32>,
    key: Option<&[u8]>,
    open_reads: bool,
    group: Option<(IpAddr, u16)>,
    state: Option<PathBuf>,
) -> Result<(), Error> {
    // Checked first: before the state file and the sockets are touched.
    if let Some(s) = seconds.filter(|s| s.is_nan() || *s < 0.0) {
        return Err(Error::Invalid(format!("seconds = {s}: must be a number of at least 0")));
    }
    let auth = match key {
        None if !open_reads => return Err(Error::Invalid("open_reads=False needs a key: without one every request is served".into())),
        None => None,
        Some(key) => Some(Auth { key: swarm_key(key)?, open_reads }),
    };
    let group = match group {
        None => None,
        Some((IpAddr::V4(ip), port)) => Some(SocketAddrV4::new(ip, port)),
        Some((ip, _)) => return Err(Error::Invalid(format!("group {ip}: multicast discovery is IPv4 only"))),
    };
    // Before serving, so that no token of this run was issued by an earlier one.
    let epoch = state.as_deref().map(next_epoch).transpose()?;
    let defaults = HostConfig::default();
    let base = SocketAddr::from(bind);
    let config = HostConfig { count, base, tick_ms: tick_ms.unwrap_or(defaults.tick_ms), group, epoch: epoch.unwrap_or(0), auth, ..defaults };
    let host = Host::bind(config)?;
    let addresses: Vec<String> = host.addresses()?.iter().map(ToString::to_string).collect();
    ready.call1((addresses, host.group()?.map(|group| group.to_string()), epoch))?;
    // A wait past what the clock can hold is none: the motes serve until stopped.
    let deadline = match seconds {
        Some(s) => Duration::try_from_secs_f64(s).ok().and_then(|wait| Instant::now().checked_add(wait)),
        None => None,
    };
    let running = host.spawn(Arc::new(AtomicBool::new(false)), deadline)?;
    let mut signal = Ok(());
    while !running.is_finished() {
        py.detach(|| std::thread::sleep(Duration::from_millis(100)));
        signal = py.check_signals();
        if signal.is_err() {
            running.stop();
            break;
        }
    }
    py.detach(|| running.join())?;
    Ok(signal?)
}

/// Run a fault campaign (forage_mote::campaign) without the GIL; its report, and whether
/// it `holds`, as a dict.
#[pyfunction]
#[pyo3(signature = (robots, beacons, rounds, faults, double_send, seed))]
fn run_campaign<'py>(
    py: Python<'py>,
    robots: u32,
    beacons: u32,
    rounds: u64,
    faults: &Bound<'py, PyDict>,
    double_send: bool,
    seed: u64,
) -> Result<Bound<'py, PyAny>, Error> {
    /// The report, with its verdict.
    #[derive(Serialize)]
    struct Figures {
        #[serde(flatten)]
        report: CampaignReport,
        holds: bool,
    }
    let faults: Faults = pythonize::depythonize(faults).map_err(|e| Error::Invalid(format!("faults do not match the core's: {e}")))?;
    let faults = faults.checked().map_err(Error::Invalid)?;
    if robots == 0 || beacons == 0 {
        return Err(Error::Invalid("a campaign needs at least one robot and one beacon".into()));
    }
    let mut config = CampaignConfig { robots, beacons, rounds, faults, seed, ..CampaignConfig::default() };
    config.client.double_send = double_send;
    // Ctrl-C: the campaign asks every thousand steps, and stops.
    let mut interrupted = None;
    let report = py.detach(|| {
        campaign::run_until(&config, || Python::attach(|py| py.check_signals()).map_err(|error| interrupted = Some(error)).is_err())
    });
    if let Some(error) = interrupted {
        return Err(Error::Python(error));
    }
    python_of(py, &Figures { holds: report.holds(), report })
}

#[pymodule]
fn _core(module: &Bound<'_, PyModule>) -> PyResult<()> {
    keep_panic_messages();
    module.add_class::<Simulation>()?;
    module.add_function(wrap_pyfunction!(fork_refusal, module)?)?;
    module.add_function(wrap_pyfunction!(serve_motes, module)?)?;
    module.add_function(wrap_pyfunction!(run_campaign, module)?)?;
    module.add("MEASUREMENT_COLUMNS", columns())?;
    module.add("MEASUREMENT_WINDOW_COLUMNS", window_columns())?;
    module.add("EXCHANGE_LIFETIME_MS", forage_mote::timing::EXCHANGE_LIFETIME_MS)?;
    module.add("DEFAULT_TICK_MS", forage_mote::timing::DEFAULT_TICK_MS)?;
    module.add("ACK_TIMEOUT_MS", forage_mote::timing::ACK_TIMEOUT_MS)?;
    module.add("MAX_RETRANSMIT", forage_mote::timing::MAX_RETRANSMIT)?;
    module.add("ALL_COAP_NODES", ALL_COAP_NODES.to_string())?;
    module.add("PROGRAMS", forage_sim::snapshot::PROGRAMS.to_vec())?;
    module.add("PROFILE_OPTIMISED", cfg!(profile_optimised))?;
    module.add("PLACES", forage_sim::snapshot::PLACES.to_vec())?;
    Ok(())
}
