//! beaconforage._core: the Python face of forage-sim, of forage-hil (beacons on the network) and of forage-mote's UDP
//! host. Thin by design: convert arguments, call the engine, convert back. The API is documented once, in `_core.pyi`.

use std::net::{IpAddr, SocketAddr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use forage_hil::{BeaconsOnNetwork, NetworkOptions};
use forage_mote::codec::{Auth, KEY_LEN};
use forage_mote::epoch::next_epoch;
use forage_mote::host::{Host, HostConfig, ALL_COAP_NODES, COAP_PORT};
use forage_mote::campaign::{self, CampaignConfig};
use forage_mote::radio::Faults;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use forage_sim::{columns, window_columns, Scenario};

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
    fn new(scenario: &Bound<'_, PyDict>, seed: u64, network: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let scenario = scenario_of(scenario)?;
        let Some(network) = network else {
            let inner = unwound(|| forage_sim::Simulation::new(&scenario, seed))?.map_err(|e| PyValueError::new_err(e.0))?;
            return Ok(Simulation { inner, network: None });
        };
        let item = |key: &str| network.get_item(key)?.ok_or_else(|| PyValueError::new_err(format!("network: no {key}")));
        let faults = Faults {
            loss: item("loss")?.extract()?,
            duplication: item("duplication")?.extract()?,
            max_delay_ms: item("max_delay_ms")?.extract()?,
        };
        let options = NetworkOptions {
            faults: faults.checked().map_err(PyValueError::new_err)?,
            double_send: item("double_send")?.extract()?,
            key: item("key")?.extract::<Option<Vec<u8>>>()?.map(|key| swarm_key(&key)).transpose()?,
            ..NetworkOptions::default()
        };
        let (inner, network) = unwound(|| forage_hil::simulation(&scenario, seed, &options))?.map_err(|e| match e {
            forage_hil::NetworkError::Io(error) => PyOSError::new_err(error.to_string()),
            other => PyValueError::new_err(other.to_string()),
        })?;
        Ok(Simulation { inner, network: Some(network) })
    }

    /// What went over the network, when the beacons are on it.
    fn network_stats<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(network) = &self.network else { return Ok(None) };
        let stats = network.stats();
        let dict = PyDict::new(py);
        dict.set_item("motes", network.addresses().len())?;
        dict.set_item("exchanges", stats.links.exchanges)?;
        dict.set_item("datagrams", stats.links.datagrams)?;
        dict.set_item("no_replies", stats.links.no_replies)?;
        dict.set_item("renewals", stats.links.renewals)?;
        dict.set_item("leases_lost", stats.links.leases_lost)?;
        dict.set_item("radio_sent", stats.radio.sent)?;
        dict.set_item("radio_lost", stats.radio.lost)?;
        dict.set_item("radio_duplicated", stats.radio.duplicated)?;
        Ok(Some(dict))
    }

    /// What went over the beacons' radio in process so far: robots' calls, motes' broadcasts.
    fn radio_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        pythonize::pythonize(py, &self.inner.world().radio).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Run up to `steps` more steps, without the GIL, taking it back every
    /// `SIGNAL_CHECK` of wall time so that Ctrl-C stops a run of any length at once.
    fn advance(&mut self, py: Python<'_>, steps: u64) -> PyResult<()> {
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
    fn amend(&mut self, scenario: &Bound<'_, PyDict>) -> PyResult<()> {
        if self.network.is_some() {
            return Err(PyValueError::new_err("a run with its beacons on the network cannot be forked"));
        }
        let scenario = scenario_of(scenario)?;
        self.inner.amend(&scenario).map_err(|e| PyValueError::new_err(e.0))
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
    fn layout<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        pythonize::pythonize(py, &self.inner.world().layout()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The world now, column by column: `robots` and `beacons` map a field to a list.
    fn snapshot<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.world().snapshot();
        let robots = PyDict::new(py);
        let r = &s.robots;
        robots.set_item("x", r.iter().map(|v| v.x).collect::<Vec<_>>())?;
        robots.set_item("y", r.iter().map(|v| v.y).collect::<Vec<_>>())?;
        robots.set_item("heading", r.iter().map(|v| v.heading).collect::<Vec<_>>())?;
        robots.set_item("released", r.iter().map(|v| v.released).collect::<Vec<_>>())?;
        robots.set_item("ferrying", r.iter().map(|v| v.ferrying).collect::<Vec<_>>())?;
        robots.set_item("food", r.iter().map(|v| v.food).collect::<Vec<_>>())?;
        robots.set_item("beacons_carried", r.iter().map(|v| v.beacons_carried).collect::<Vec<_>>())?;
        robots.set_item("c", r.iter().map(|v| v.c).collect::<Vec<_>>())?;
        robots.set_item("p", r.iter().map(|v| v.p).collect::<Vec<_>>())?;
        robots.set_item("n", r.iter().map(|v| v.n).collect::<Vec<_>>())?;
        robots.set_item("program", r.iter().map(|v| v.program).collect::<Vec<_>>())?;
        let beacons = PyDict::new(py);
        let b = &s.beacons;
        beacons.set_item("id", b.iter().map(|v| v.id).collect::<Vec<_>>())?;
        beacons.set_item("kind", b.iter().map(|v| v.kind).collect::<Vec<_>>())?;
        beacons.set_item("x", b.iter().map(|v| v.x).collect::<Vec<_>>())?;
        beacons.set_item("y", b.iter().map(|v| v.y).collect::<Vec<_>>())?;
        beacons.set_item("place", b.iter().map(|v| v.place).collect::<Vec<_>>())?;
        beacons.set_item("deployed", b.iter().map(|v| v.deployed).collect::<Vec<_>>())?;
        beacons.set_item("lock", b.iter().map(|v| v.lock).collect::<Vec<_>>())?;
        beacons.set_item("disused", b.iter().map(|v| v.disused).collect::<Vec<_>>())?;
        beacons.set_item("foraging", b.iter().map(|v| v.foraging).collect::<Vec<_>>())?;
        beacons.set_item("ferrying", b.iter().map(|v| v.ferrying).collect::<Vec<_>>())?;
        beacons.set_item("wandering", b.iter().map(|v| v.wandering).collect::<Vec<_>>())?;
        let snapshot = PyDict::new(py);
        snapshot.set_item("step", s.step)?;
        snapshot.set_item("pellets_delivered", s.pellets_delivered)?;
        snapshot.set_item("robots", robots)?;
        snapshot.set_item("beacons", beacons)?;
        snapshot.set_item("activity", s.activity)?;
        Ok(snapshot)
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

/// A scenario dict (`Scenario.to_core()`) as the core's type.
fn scenario_of(scenario: &Bound<'_, PyDict>) -> PyResult<Scenario> {
    pythonize::depythonize(scenario).map_err(|e| PyValueError::new_err(format!("scenario does not match the core's schema: {e}")))
}

/// Why a run under `in_force` at step `at` cannot go on under `fork`, or None
/// (`forage_sim::scenario::fork_refusal`).
#[pyfunction]
fn fork_refusal(in_force: &Bound<'_, PyDict>, fork: &Bound<'_, PyDict>, at: u64) -> PyResult<Option<String>> {
    Ok(forage_sim::scenario::fork_refusal(&scenario_of(in_force)?, &scenario_of(fork)?, at))
}

/// `work()`, with a Rust panic turned into a Python RuntimeError (an `Exception`, which a
/// notebook or a sweep catches, unlike PyO3's PanicException): a panic is a bug of the
/// simulator, never of the input, which Python validated.
fn unwound<T>(work: impl FnOnce() -> T) -> PyResult<T> {
    let outer = CATCHING.with(|catching| catching.replace(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
    CATCHING.with(|catching| catching.set(outer));
    result.map_err(|_| {
        let what = PANIC.with(|last| last.take()).unwrap_or_else(|| "a panic".into());
        PyRuntimeError::new_err(format!("the simulator failed ({what}); this is a bug, please report it with the scenario and seed"))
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

fn swarm_key(key: &[u8]) -> PyResult<[u8; KEY_LEN]> {
    key.try_into().map_err(|_| PyValueError::new_err(format!("a swarm key is {KEY_LEN} bytes, not {}", key.len())))
}

/// Serve `count` virtual motes on consecutive UDP ports from `bind` (a port of 0: free
/// ports) and on the multicast `group` (None: 224.0.1.187:5683 with an IPv4 `bind`, no
/// group with IPv6), call `ready` with their addresses, the group's and the epoch, and
/// serve until `seconds` pass (None: forever) or a signal raises (Ctrl-C), without the
/// GIL between signal checks.
#[pyfunction]
#[pyo3(signature = (count, bind, ready, seconds=None, tick_ms=None, key=None, open_reads=true, group=None, join_group=true, state=None))]
#[allow(clippy::too_many_arguments)] // the keyword arguments of one Python function
fn serve_motes(
    py: Python<'_>,
    count: u32,
    bind: &str,
    ready: &Bound<'_, PyAny>,
    seconds: Option<f64>,
    tick_ms: Option<u32>,
    key: Option<&[u8]>,
    open_reads: bool,
    group: Option<&str>,
    join_group: bool,
    state: Option<PathBuf>,
) -> PyResult<()> {
    let base = bind
        .parse::<SocketAddr>()
        .or_else(|_| bind.parse::<IpAddr>().map(|ip| SocketAddr::new(ip, COAP_PORT)))
        .map_err(|_| PyValueError::new_err(format!("--bind {bind}: not an address like 127.0.0.1:5683")))?;
    let auth = match key {
        None if !open_reads => return Err(PyValueError::new_err("open_reads=False needs a key: without one every request is served")),
        None => None,
        Some(key) => Some(Auth { key: swarm_key(key)?, open_reads }),
    };
    let group = match (join_group, group) {
        (false, Some(_)) => return Err(PyValueError::new_err("--group and --no-group exclude each other")),
        (false, None) => None,
        (true, None) => base.is_ipv4().then_some(ALL_COAP_NODES),
        (true, Some(group)) => Some(
            group
                .parse::<SocketAddrV4>()
                .or_else(|_| group.parse().map(|ip| SocketAddrV4::new(ip, COAP_PORT)))
                .map_err(|_| PyValueError::new_err(format!("--group {group}: not an IPv4 address like 224.0.1.187:5683")))?,
        ),
    };
    // Before serving, so that no token of this run was issued by an earlier one.
    let epoch = state.as_deref().map(next_epoch).transpose()?;
    let defaults = HostConfig::default();
    let config = HostConfig { count, base, tick_ms: tick_ms.unwrap_or(defaults.tick_ms), group, epoch: epoch.unwrap_or(0), auth, ..defaults };
    let host = Host::bind(config).map_err(|e| PyOSError::new_err(e.to_string()))?;
    let addresses: Vec<String> = host.addresses()?.iter().map(ToString::to_string).collect();
    ready.call1((addresses, host.group()?.map(|group| group.to_string()), epoch))?;
    let deadline = seconds.map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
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
    signal
}

/// Run a fault campaign (forage_mote::campaign) without the GIL; its figures as a dict.
#[pyfunction]
#[pyo3(signature = (robots, beacons, rounds, loss, duplication, max_delay_ms, double_send, seed))]
#[allow(clippy::too_many_arguments)] // one Python keyword each
fn run_campaign<'py>(
    py: Python<'py>,
    robots: u32,
    beacons: u32,
    rounds: u64,
    loss: f64,
    duplication: f64,
    max_delay_ms: u32,
    double_send: bool,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let faults = Faults { loss, duplication, max_delay_ms }.checked().map_err(PyValueError::new_err)?;
    if robots == 0 || beacons == 0 {
        return Err(PyValueError::new_err("a campaign needs at least one robot and one beacon"));
    }
    let mut config = CampaignConfig { robots, beacons, rounds, faults, seed, ..CampaignConfig::default() };
    config.client.double_send = double_send;
    // Ctrl-C: the campaign asks every thousand steps, and stops.
    let mut interrupted = None;
    let report = py.detach(|| {
        campaign::run_until(&config, || Python::attach(|py| py.check_signals()).map_err(|error| interrupted = Some(error)).is_err())
    });
    if let Some(error) = interrupted {
        return Err(error);
    }
    let figures = PyDict::new(py);
    for (name, value) in [
        ("lock_requests", report.lock_requests),
        ("locks_granted", report.locks_granted),
        ("locks_refused", report.locks_refused),
        ("writes_acknowledged", report.writes_acknowledged),
        ("writes_applied", report.writes_applied),
        ("writes_refused", report.writes_refused),
        ("double_holders", report.double_holders),
        ("false_holders", report.false_holders),
        ("writes_applied_twice", report.writes_applied_twice),
        ("acknowledged_writes_lost", report.acknowledged_writes_lost),
        ("beacons_miscounted", report.beacons_miscounted),
        ("longest_step_ms", report.longest_step_ms),
        ("virtual_ms", report.virtual_ms),
        ("datagrams_sent", report.radio.sent),
        ("datagrams_lost", report.radio.lost),
        ("datagrams_duplicated", report.radio.duplicated),
        ("exchanges", report.links.exchanges),
        ("no_replies", report.links.no_replies),
        ("lease_renewals", report.links.renewals),
        ("leases_lost", report.links.leases_lost),
    ] {
        figures.set_item(name, value)?;
    }
    figures.set_item("holds", report.holds())?;
    Ok(figures)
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
    module.add("PROGRAMS", forage_sim::snapshot::PROGRAMS.to_vec())?;
    module.add("PLACES", forage_sim::snapshot::PLACES.to_vec())?;
    Ok(())
}
