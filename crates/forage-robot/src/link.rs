//! The robot's beacon link: the controller's calls go to a radio thread, which speaks
//! CoAP to the beacons' motes ([`MoteLink`], docs/protocol.md) over a UDP socket, and the
//! control loop keeps running while an exchange waits for its answer or retransmits. The
//! radio thread also renews the leases of the locks the robot holds while it is idle.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::future::Future;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::pin::Pin;
use std::rc::Rc;
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::task::{Context, Poll};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use forage_core::{BeaconId, BeaconLink, BeaconReading, LinkError, Pheromones, RobotId, Status, Tick};
use forage_mote::client::{complete, ClientConfig, LinkStats, MoteLink, Transport};
use forage_mote::codec::MAX_DATAGRAM;

/// Datagrams to the beacons' motes on one UDP socket, timed by the robot's own clock. The
/// beacon clock is read as the robot's time since start in the beacons' ticks: only
/// durations matter (leases), and the client keeps a margin for the drift between clocks.
pub struct UdpTransport {
    socket: UdpSocket,
    motes: HashMap<BeaconId, SocketAddr>,
    beacons: HashMap<SocketAddr, BeaconId>,
    started: Instant,
    tick_ms: u64,
}

impl UdpTransport {
    /// A socket on `bind` to the motes at `motes`, whose ticks are `tick_ms` long.
    pub fn bind(bind: SocketAddr, motes: HashMap<BeaconId, SocketAddr>, tick_ms: u32) -> io::Result<UdpTransport> {
        let socket = UdpSocket::bind(bind)?;
        let beacons = motes.iter().map(|(&beacon, &address)| (address, beacon)).collect();
        Ok(UdpTransport { socket, motes, beacons, started: Instant::now(), tick_ms: u64::from(tick_ms.max(1)) })
    }
}

impl Transport for UdpTransport {
    fn send(&mut self, beacon: BeaconId, datagram: &[u8]) {
        if let Some(address) = self.motes.get(&beacon) {
            let _ = self.socket.send_to(datagram, address); // a lost datagram is retransmitted
        }
    }

    fn receive(&mut self, until_ms: u64) -> Option<(BeaconId, Vec<u8>)> {
        let mut buffer = [0u8; MAX_DATAGRAM];
        loop {
            let left = until_ms.checked_sub(self.now_ms()).filter(|&ms| ms > 0)?;
            self.socket.set_read_timeout(Some(Duration::from_millis(left))).ok()?;
            match self.socket.recv_from(&mut buffer) {
                Ok((len, from)) => match self.beacons.get(&from) {
                    Some(&beacon) => return Some((beacon, buffer[..len].to_vec())),
                    None => continue, // not one of our motes
                },
                Err(error) if matches!(error.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => return None,
                Err(_) => continue, // an ICMP error of an earlier send, on some systems
            }
        }
    }

    fn now_ms(&self) -> u64 {
        self.started.elapsed().as_millis() as u64
    }

    fn beacon_now(&self) -> Tick {
        self.now_ms() / self.tick_ms
    }
}

type Job = Box<dyn FnOnce(&mut MoteLink<UdpTransport>) + Send>;

/// The controller's beacon link on a real robot: each call is handed to the radio thread
/// and its future is ready when the exchange is over, so the control loop never waits.
pub struct RadioLink {
    jobs: Option<Sender<Job>>,
    /// Set when the robot stops: calls still queued are dropped, not made.
    stopping: Arc<AtomicBool>,
    /// The radio thread's last word: what the link did.
    done: Receiver<LinkStats>,
    readings: Readings,
}

/// The last reading of each beacon, for telemetry.
pub type Readings = Rc<RefCell<BTreeMap<BeaconId, BeaconReading>>>;

/// How often the idle radio thread renews leases.
const MAINTAIN_EVERY: Duration = Duration::from_millis(100);

impl RadioLink {
    /// The link of robot `robot` over `transport`, on a thread of its own.
    pub fn spawn(robot: RobotId, transport: UdpTransport, config: ClientConfig, seed: u64) -> io::Result<RadioLink> {
        let (jobs, inbox) = mpsc::channel::<Job>();
        let (report, done) = mpsc::channel();
        let stopping = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&stopping);
        thread::Builder::new().name("radio".into()).spawn(move || {
            let mut link = MoteLink::new(robot, transport, config, seed);
            loop {
                match inbox.recv_timeout(MAINTAIN_EVERY) {
                    Ok(job) if !stop.load(Ordering::SeqCst) => job(&mut link),
                    Ok(_) => {}
                    Err(mpsc::RecvTimeoutError::Timeout) => link.maintain(),
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
            }
            // The robot stops: it lets go of what it held rather than have the beacons
            // wait out the leases.
            for held in link.held() {
                let _ = complete(link.unlock(held.beacon));
            }
            let _ = report.send(link.stats());
        })?;
        Ok(RadioLink { jobs: Some(jobs), stopping, done, readings: Readings::default() })
    }

    /// The last reading of each beacon read so far.
    pub fn readings(&self) -> Readings {
        Rc::clone(&self.readings)
    }

    /// Stop the radio: calls still queued are dropped, the exchange under way ends, the
    /// locks held are released; what the link did, if that was over within `patience`
    /// (else the radio thread is left to finish on its own).
    pub fn finish(mut self, patience: Duration) -> Option<LinkStats> {
        self.stopping.store(true, Ordering::SeqCst);
        self.jobs = None;
        self.done.recv_timeout(patience).ok()
    }

    /// Run `call` on the radio thread; its answer, when it comes.
    fn call<R: Send + 'static>(
        &self,
        call: impl FnOnce(&mut MoteLink<UdpTransport>) -> Result<R, LinkError> + Send + 'static,
    ) -> Answer<R> {
        let (answer, inbox) = mpsc::channel();
        if let Some(jobs) = &self.jobs {
            let _ = jobs.send(Box::new(move |link: &mut MoteLink<UdpTransport>| {
                let _ = answer.send(call(link));
            }));
        }
        Answer(inbox)
    }
}

impl Drop for RadioLink {
    fn drop(&mut self) {
        self.stopping.store(true, Ordering::SeqCst); // the thread releases and ends alone
    }
}

/// A call's answer from the radio thread: pending until the exchange is over.
struct Answer<R>(Receiver<Result<R, LinkError>>);

impl<R> Future for Answer<R> {
    type Output = Result<R, LinkError>;
    fn poll(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Self::Output> {
        match self.0.try_recv() {
            Ok(answer) => Poll::Ready(answer),
            Err(TryRecvError::Empty) => Poll::Pending, // the control loop polls again next tick
            Err(TryRecvError::Disconnected) => Poll::Ready(Err(LinkError::NoReply)),
        }
    }
}

impl BeaconLink for RadioLink {
    async fn read(&mut self, beacon: BeaconId) -> Result<BeaconReading, LinkError> {
        let answer = self.call(move |link| complete(link.read(beacon))).await;
        if let Ok(reading) = answer {
            self.readings.borrow_mut().insert(beacon, reading);
        }
        answer
    }
    async fn write_pheromones(&mut self, beacon: BeaconId, pheromones: Pheromones, expected_version: u64) -> Result<(), LinkError> {
        self.call(move |link| complete(link.write_pheromones(beacon, pheromones, expected_version))).await
    }
    async fn touch(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.call(move |link| complete(link.touch(beacon))).await
    }
    async fn lock(&mut self, beacon: BeaconId) -> Result<bool, LinkError> {
        self.call(move |link| complete(link.lock(beacon))).await
    }
    async fn unlock(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.call(move |link| complete(link.unlock(beacon))).await
    }
    async fn set_status(&mut self, beacon: BeaconId, status: Status) -> Result<(), LinkError> {
        self.call(move |link| complete(link.set_status(beacon, status))).await
    }
}
