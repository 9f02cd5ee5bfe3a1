//! The simulator's side of the controller's two interfaces.
//!
//! Each robot's controller runs as a coroutine. When it awaits a body or link call, the
//! call leaves a [`Request`] in the robot's [`Exchange`] and waits for a [`Reply`]. The
//! world answers radio messages and instantaneous actions at once, in the same step, and
//! answers a motor program when the program ends, steps later. The controller sees only
//! the replies: no world type crosses this boundary.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use atomic_refcell::{AtomicRefCell, AtomicRefMut};

use forage_core::{
    BeaconId, BeaconLink, BeaconReading, Body, Counters, LinkError, Mode, Pheromones, RobotState, Sighting, Status, Travel,
    Vec2, Walk,
};

/// A call from the controller, waiting for the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    // Motor programs: they take steps.
    Look,
    TravelTo(BeaconId),
    WalkTo(Vec2),
    SpiralSearch(Option<BeaconId>),
    // Instantaneous actions of the body.
    PickUp(BeaconId),
    PutDown(BeaconId),
    TakeFromDispenser,
    DispenserHasBeacons,
    ReturnToDispenser(BeaconId),
    PickUpFood,
    DropFood,
    // Radio messages to beacons.
    Read(BeaconId),
    WritePheromones { beacon: BeaconId, pheromones: Pheromones, expected_version: u64 },
    Touch(BeaconId),
    Lock(BeaconId),
    Unlock(BeaconId),
    SetStatus(BeaconId, Status),
}

impl Request {
    /// A radio message to a beacon (the rest are the body's)?
    pub fn is_radio(&self) -> bool {
        matches!(
            self,
            Request::Read(_)
                | Request::WritePheromones { .. }
                | Request::Touch(_)
                | Request::Lock(_)
                | Request::Unlock(_)
                | Request::SetStatus(..)
        )
    }
}

/// The world's answer to a [`Request`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reply {
    /// Done; for `Look`, the sightings are in [`Exchange::sightings`].
    Done,
    Flag(bool),
    Travel(Travel),
    Walk(Walk),
    Beacon(Option<BeaconId>),
    Reading(Result<BeaconReading, LinkError>),
    Link(Result<(), LinkError>),
    Lock(Result<bool, LinkError>),
}

/// What the controller last reported of itself (see [`Body::report`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    pub mode: Mode,
    pub c: Option<BeaconId>,
    pub p: Option<BeaconId>,
    pub n: Option<BeaconId>,
    pub beacons_carried: u32,
    pub food: bool,
    pub loop_iterations: u64,
    pub counters: Counters,
}

impl Telemetry {
    /// The telemetry of a robot that has not started yet.
    pub const START: Telemetry = Telemetry {
        mode: Mode::Foraging,
        c: None,
        p: None,
        n: None,
        beacons_carried: 0,
        food: false,
        loop_iterations: 0,
        counters: Counters::ZERO,
    };
}

/// One robot's mailbox between its controller and the world.
#[derive(Debug)]
pub struct Exchange {
    pub request: Option<Request>,
    pub reply: Option<Reply>,
    /// The sightings of the last finished `Look` (reused buffer).
    pub sightings: Vec<Sighting>,
    pub telemetry: Telemetry,
}

/// A mailbox shared by a controller's port and the simulation that polls it. They take
/// turns, on one thread, so a borrow never waits: it is a flag set and cleared (one atomic
/// operation), where a mutex would cost two, and a request costs three borrows in all.
pub type SharedExchange = Arc<AtomicRefCell<Exchange>>;

impl Exchange {
    /// A shared, empty mailbox.
    pub fn shared() -> SharedExchange {
        Arc::new(AtomicRefCell::new(Exchange { request: None, reply: None, sightings: Vec::new(), telemetry: Telemetry::START }))
    }
}

/// Borrow a mailbox. The simulation and the controller take turns, so it is never
/// borrowed already; if it were, the panic says where.
pub fn open(exchange: &AtomicRefCell<Exchange>) -> AtomicRefMut<'_, Exchange> {
    exchange.borrow_mut()
}

/// The controller's end of a mailbox.
#[derive(Clone, Debug)]
pub struct Port {
    exchange: SharedExchange,
}

impl Port {
    /// A port on `exchange`.
    pub fn new(exchange: SharedExchange) -> Self {
        Port { exchange }
    }

    fn call(&self, request: Request) -> Call<'_> {
        Call { exchange: &self.exchange, request: Some(request) }
    }
}

/// A call under way: its first poll leaves the request, a later one takes the reply.
struct Call<'a> {
    exchange: &'a AtomicRefCell<Exchange>,
    request: Option<Request>,
}

impl Future for Call<'_> {
    type Output = Reply;

    fn poll(mut self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Reply> {
        let mut exchange = open(self.exchange);
        match self.request.take() {
            Some(request) => {
                exchange.request = Some(request);
                Poll::Pending
            }
            None => exchange.reply.take().map_or(Poll::Pending, Poll::Ready),
        }
    }
}

fn mismatch(request: &str, reply: Reply) -> ! {
    panic!("the world answered {request} with {reply:?}")
}

/// The simulated body of one robot.
pub struct SimBody(pub Port);

/// The simulated radio of one robot.
pub struct SimLink(pub Port);

impl Body for SimBody {
    async fn look(&mut self, seen: &mut Vec<Sighting>) {
        match self.0.call(Request::Look).await {
            Reply::Done => {
                seen.clear();
                seen.extend_from_slice(&open(&self.0.exchange).sightings);
            }
            other => mismatch("Look", other),
        }
    }
    async fn travel_to(&mut self, beacon: BeaconId) -> Travel {
        match self.0.call(Request::TravelTo(beacon)).await {
            Reply::Travel(outcome) => outcome,
            other => mismatch("TravelTo", other),
        }
    }
    async fn walk_to(&mut self, offset: Vec2) -> Walk {
        match self.0.call(Request::WalkTo(offset)).await {
            Reply::Walk(outcome) => outcome,
            other => mismatch("WalkTo", other),
        }
    }
    async fn spiral_search(&mut self, ignore: Option<BeaconId>) -> bool {
        self.flag(Request::SpiralSearch(ignore), "SpiralSearch").await
    }
    async fn pick_up(&mut self, beacon: BeaconId) -> bool {
        self.flag(Request::PickUp(beacon), "PickUp").await
    }
    async fn put_down(&mut self, beacon: BeaconId) {
        self.done(Request::PutDown(beacon), "PutDown").await
    }
    async fn take_from_dispenser(&mut self) -> Option<BeaconId> {
        match self.0.call(Request::TakeFromDispenser).await {
            Reply::Beacon(beacon) => beacon,
            other => mismatch("TakeFromDispenser", other),
        }
    }
    async fn dispenser_has_beacons(&mut self) -> bool {
        self.flag(Request::DispenserHasBeacons, "DispenserHasBeacons").await
    }
    async fn return_to_dispenser(&mut self, beacon: BeaconId) {
        self.done(Request::ReturnToDispenser(beacon), "ReturnToDispenser").await
    }
    async fn pick_up_food(&mut self) {
        self.done(Request::PickUpFood, "PickUpFood").await
    }
    async fn drop_food(&mut self) -> bool {
        self.flag(Request::DropFood, "DropFood").await
    }
    fn report(&mut self, state: &RobotState) {
        open(&self.0.exchange).telemetry = Telemetry {
            mode: state.mode,
            c: state.c,
            p: state.p,
            n: state.n,
            beacons_carried: state.carrying.len() as u32,
            food: state.food,
            loop_iterations: state.loop_iterations,
            counters: state.counters,
        };
    }
}

impl SimBody {
    async fn flag(&self, request: Request, name: &str) -> bool {
        match self.0.call(request).await {
            Reply::Flag(flag) => flag,
            other => mismatch(name, other),
        }
    }
    async fn done(&self, request: Request, name: &str) {
        match self.0.call(request).await {
            Reply::Done => {}
            other => mismatch(name, other),
        }
    }
}

impl SimLink {
    async fn link(&self, request: Request, name: &str) -> Result<(), LinkError> {
        match self.0.call(request).await {
            Reply::Link(result) => result,
            other => mismatch(name, other),
        }
    }
}

impl BeaconLink for SimLink {
    async fn read(&mut self, beacon: BeaconId) -> Result<BeaconReading, LinkError> {
        match self.0.call(Request::Read(beacon)).await {
            Reply::Reading(result) => result,
            other => mismatch("Read", other),
        }
    }
    async fn write_pheromones(
        &mut self,
        beacon: BeaconId,
        pheromones: Pheromones,
        expected_version: u64,
    ) -> Result<(), LinkError> {
        self.link(Request::WritePheromones { beacon, pheromones, expected_version }, "WritePheromones").await
    }
    async fn touch(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.link(Request::Touch(beacon), "Touch").await
    }
    async fn lock(&mut self, beacon: BeaconId) -> Result<bool, LinkError> {
        match self.0.call(Request::Lock(beacon)).await {
            Reply::Lock(result) => result,
            other => mismatch("Lock", other),
        }
    }
    async fn unlock(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.link(Request::Unlock(beacon), "Unlock").await
    }
    async fn set_status(&mut self, beacon: BeaconId, status: Status) -> Result<(), LinkError> {
        self.link(Request::SetStatus(beacon, status), "SetStatus").await
    }
}
