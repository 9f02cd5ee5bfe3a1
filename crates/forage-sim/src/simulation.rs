//! A run: the world, one controller coroutine per robot, and the step pipeline.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Waker};

use forage_core::{rng_stream, Controller, ControllerParams, RobotId, Vec2};

use rand_chacha::ChaCha8Rng;

use crate::events::apply_events;
use crate::exchange::exchange_pheromones;
use crate::measure::{Measurement, Totals};
use crate::motion::{advance_programs, is_free};
use crate::program::Program;
use crate::port::{open, Exchange, Port, Reply, SharedExchange, SimBody, SimLink};
use crate::scenario::{fork_refusal, Scenario};
use crate::sensing::check_sight;
use crate::world::{constants_of, Answer, RemoteBeacons, SetupError, World};

/// A controller that makes this many calls in one step without starting a motor program
/// is stuck in a loop: a bug, reported loudly rather than hanging the run.
const MAX_CALLS_PER_STEP: usize = 100_000;

/// A robot's controller as the simulation polls it: `Controller::top_level`, boxed. Send
/// + Sync so a Simulation can live in a Python object and run without the GIL.
pub type Coroutine = Pin<Box<dyn Future<Output = ()> + Send + Sync>>;

/// What a robot's controller is made of, but its beacon link (see
/// [`Simulation::with_remote_beacons`]).
pub struct RobotSetup {
    pub id: RobotId,
    pub params: ControllerParams,
    /// The robot's own random stream.
    pub rng: ChaCha8Rng,
    pub body: SimBody,
    /// The robot's mailbox, for a simulated link.
    pub exchange: SharedExchange,
}

/// One robot's controller, suspended between calls.
struct Driver {
    coroutine: Coroutine,
    exchange: SharedExchange,
}

/// One run of a scenario with a seed: a pure function of the two.
pub struct Simulation {
    world: World,
    drivers: Vec<Driver>,
    /// The scenario in force: the one set up, or the last `amend`'s.
    scenario: Scenario,
    measurements: Vec<Measurement>,
    /// The totals at the last measurement, which the next one's windows count from.
    measured: Totals,
}

impl Simulation {
    /// Set up `scenario` with `seed` at step 0.
    pub fn new(scenario: &Scenario, seed: u64) -> Result<Simulation, SetupError> {
        let world = World::new(scenario, seed)?;
        Ok(Simulation::with_controllers(scenario, seed, world, |robot| {
            let link = SimLink(Port::new(robot.exchange.clone()));
            let mut controller = Controller::new(robot.id, robot.params, robot.rng, robot.body, link);
            Box::pin(async move { controller.top_level().await })
        }))
    }

    /// Hardware in the loop: set up `scenario` with `seed`, then let `connect` move the
    /// beacons' memory out of the world (it gets the world at step 0 to copy it from),
    /// and `start` each robot's controller with a beacon link of its own, in robot order.
    /// The bodies stay simulated; the step pipeline is the same.
    pub fn with_remote_beacons<E: From<SetupError>>(
        scenario: &Scenario,
        seed: u64,
        connect: impl FnOnce(&World) -> Result<Arc<dyn RemoteBeacons>, E>,
        start: impl FnMut(RobotSetup) -> Coroutine,
    ) -> Result<Simulation, E> {
        let mut world = World::new(scenario, seed)?;
        world.beacons.remote = Some(connect(&world)?);
        Ok(Simulation::with_controllers(scenario, seed, world, start))
    }

    fn with_controllers(scenario: &Scenario, seed: u64, world: World, mut start: impl FnMut(RobotSetup) -> Coroutine) -> Simulation {
        let params = scenario.controller.params(&scenario.probabilities, scenario.beacons.range, scenario.robots.max_beacons_held);
        let drivers = (0..world.robots.len())
            .map(|i| {
                let exchange = Exchange::shared();
                let robot = RobotSetup {
                    id: RobotId(i as u32),
                    params: params.clone(),
                    rng: rng_stream(seed, i as u64 + 1),
                    body: SimBody(Port::new(exchange.clone())),
                    exchange: exchange.clone(),
                };
                Driver { coroutine: start(robot), exchange }
            })
            .collect();
        Simulation {
            world,
            drivers,
            scenario: scenario.clone(),
            measurements: Vec::new(),
            measured: Totals::default(),
        }
    }

    /// One timestep, in this order of stages:
    /// 0. `tick_remote_beacons`: with hardware in the loop, the motes' clocks read the step;
    /// 1. `release_robots`: robots due enter the field;
    /// 2. `run_controllers`: controllers whose motor program ended decide, until each
    ///    starts its next motor program (radio messages are answered at once; a survey
    ///    that ended is seen here, from where the robot stands as its controller wakes);
    /// 3. `advance_programs`: motion, collisions, turning, in robot order;
    /// 4. `check_sight`: travel sight checks and panic searches;
    /// 5. `exchange_pheromones`: motes due broadcast to the motes in range (D56; off in
    ///    the paper's scenarios);
    /// 6. `apply_events`: events scheduled for this step;
    /// 7. `record_measurements`.
    ///
    /// Pheromone decay has no stage: beacons apply it lazily when read (D1). The stages
    /// that need only the world are functions of it (`motion`, `sensing`, `exchange`,
    /// `events`); those that need the controllers or the series are the Simulation's.
    // NOTE: sensing after motion means a robot sees where everyone is after this step's
    // moves; events after sensing means a strip removal is seen from the next step on.
    pub fn step(&mut self) {
        self.world.step += 1;
        self.tick_remote_beacons();
        self.release_robots();
        self.run_controllers();
        advance_programs(&mut self.world);
        check_sight(&mut self.world);
        exchange_pheromones(&mut self.world);
        apply_events(&mut self.world, &self.scenario.events);
        self.record_measurements();
    }

    /// Run up to `steps` more steps, never past the scenario's length.
    pub fn advance(&mut self, steps: u64) {
        for _ in 0..steps.min(self.scenario.steps - self.world.step) {
            self.step();
        }
    }

    /// Run to the end.
    pub fn run_to_end(&mut self) {
        self.advance(u64::MAX);
    }

    /// Steps done.
    pub fn step_count(&self) -> u64 {
        self.world.step
    }

    /// The scenario's length in steps.
    pub fn total_steps(&self) -> u64 {
        self.scenario.steps
    }

    /// Has the run reached its last step?
    pub fn finished(&self) -> bool {
        self.world.step >= self.scenario.steps
    }

    /// The measurement series so far.
    pub fn measurements(&self) -> &[Measurement] {
        &self.measurements
    }

    /// The world, read-only (for views and tests).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// A digest (SHA-256) of all the state the run's future depends on outside the
    /// controllers' coroutines: the world (its constants and random stream too), every
    /// mailbox and the measurements. Checkpoints store it, and a replay to their step must
    /// meet it (docs/decisions.md, D52). Each value is hashed as Rust prints it for
    /// debugging, which writes every float exactly, in a fixed layout.
    pub fn state_digest(&self) -> [u8; 32] {
        use sha2::{Digest, Sha256};
        use std::fmt::Write;
        struct Hashing(Sha256);
        impl Write for Hashing {
            fn write_str(&mut self, text: &str) -> std::fmt::Result {
                self.0.update(text.as_bytes());
                Ok(())
            }
        }
        let mut hashing = Hashing(Sha256::new());
        // The random stream prints no state of its own: its position does.
        let written = write!(hashing, "{:?}|{}|{:?}|{:?}", self.world, self.world.rng.get_word_pos(), self.measurements, self.measured)
            .and_then(|()| self.drivers.iter().try_for_each(|driver| write!(hashing, "|{:?}", *open(&driver.exchange))));
        written.expect("hashing never fails");
        hashing.0.finalize().into()
    }

    /// A fork: from now on, run under `scenario`, if `fork_refusal` allows it (D52).
    pub fn amend(&mut self, scenario: &Scenario) -> Result<(), SetupError> {
        if let Some(why) = fork_refusal(&self.scenario, scenario, self.world.step) {
            return Err(SetupError(why));
        }
        self.world.constants = constants_of(scenario);
        self.scenario = scenario.clone();
        Ok(())
    }

    fn tick_remote_beacons(&mut self) {
        if let Some(remote) = &self.world.beacons.remote {
            remote.tick(self.world.step);
        }
    }

    fn release_robots(&mut self) {
        let now = self.world.step;
        // Nothing moves during this stage, so a start place found taken stays taken for
        // the robots after: each search goes on from where the last one stopped.
        let mut next_place = 0;
        for i in self.world.robots.ids() {
            let robot = &self.world.robots[i];
            if robot.released || robot.release_step >= now {
                continue;
            }
            // The nearest free start place; with none free the robot waits in the nest.
            let world = &self.world;
            let Some(offset) = world.start_places[next_place..].iter().position(|&place| is_free(world, place, None)) else {
                next_place = world.start_places.len();
                continue;
            };
            next_place += offset;
            let place = world.start_places[next_place];
            let nest = world.beacons.get(world.beacons.nearest_nest(place)).position;
            let robot = &mut self.world.robots[i];
            robot.position = place;
            robot.heading = (place - nest).normalized_or(Vec2::new(1.0, 0.0)); // D40: away from the nest
            robot.released = true;
            robot.leg_started = now;
            self.world.robot_grid.insert(i.0, place);
        }
    }

    fn run_controllers(&mut self) {
        let mut context = Context::from_waker(Waker::noop());
        for i in self.world.robots.ids() {
            let robot = &mut self.world.robots[i];
            if !robot.released {
                continue;
            }
            let driver = &mut self.drivers[i.0 as usize];
            match robot.program {
                Program::Idle => {}
                Program::Finished(reply) => open(&driver.exchange).reply = Some(reply),
                Program::Looked => {
                    let mut exchange = open(&driver.exchange);
                    self.world.look_around(i, &mut exchange.sightings);
                    exchange.reply = Some(Reply::Done);
                }
                _ => continue, // still busy
            }
            let mut started = false;
            for _ in 0..MAX_CALLS_PER_STEP {
                assert!(driver.coroutine.as_mut().poll(&mut context).is_pending(), "a controller's top level returned");
                // One borrow takes the request and leaves its answer.
                let mut exchange = open(&driver.exchange);
                let request = exchange.request.take();
                let request = request.expect("a controller waited on something other than its body or link");
                match self.world.handle(i, request) {
                    Answer::Reply(reply) => exchange.reply = Some(reply),
                    Answer::Started(program) => {
                        let robot = &mut self.world.robots[i];
                        robot.program = program;
                        // Every motor program starts with a report (Body::report), so the last one holds.
                        robot.telemetry = exchange.telemetry;
                        started = true;
                        break;
                    }
                }
            }
            assert!(started, "robot {}'s controller made {MAX_CALLS_PER_STEP} calls in one step without moving", i.0);
        }
    }

    fn record_measurements(&mut self) {
        let now = self.world.step;
        if now % self.scenario.measure_every == 0 || now == self.scenario.steps {
            let totals = Totals::of(&self.world);
            self.measurements.push(Measurement::of(&self.world, &totals, &self.measured));
            self.measured = totals;
        }
    }
}

