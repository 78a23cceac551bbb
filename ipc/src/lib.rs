//! The thin IPC layer, and the only crate of the stack that names iceoryx2: ports of a run's
//! namespace, wake-ups and the wait strategies, dead-node cleanup, and the process set-up the
//! services and the recorder share.

pub mod process;

use anyhow::{anyhow, Result};
use iceoryx2::node::NodeCleanupFailure;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use slipstream_schemas::{Command, Estimate, Log, Measurement, Sample, Timing, Truth};
use std::fmt::Debug;
use std::time::{Duration, Instant};

/// The iceoryx2 service flavour: inter-process, shared memory.
pub type Ipc = ipc::Service;
/// A publisher of one channel's samples.
pub type Pub<T> = Publisher<Ipc, T, ()>;
/// A subscriber to one channel's samples.
pub type Sub<T> = Subscriber<Ipc, T, ()>;
/// The sending end of a wake-up event.
pub type Notify = Notifier<Ipc>;

/// The queue of a loop process's subscriber: deep enough that no process ever waits on a slow
/// reader in normal operation; when one does fall behind, the publisher waits in lockstep
/// (nothing is dropped) and drops in realtime.
pub const BUFFER: usize = 256;

/// The queue of an observer's subscriber (the launcher's observer, the recorder, the live
/// bridge), and the most any subscriber of a service may ask for: 2 s at 1 kHz, so that a host
/// stall of a few hundred milliseconds, which realtime runs on a shared VM do see, costs an
/// observer no sample.
pub const OBSERVER_BUFFER: usize = 2048;

/// Who a wake-up event is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    Plant,
    Estimator,
    Controller,
}

impl Wake {
    fn name(self) -> &'static str {
        match self {
            Self::Plant => "plant",
            Self::Estimator => "estimator",
            Self::Controller => "controller",
        }
    }
}

/// A sample type that travels through the stack's services (every channel's sample).
pub trait Topic: Sample + ZeroCopySend + Debug {}

impl<T: Sample + ZeroCopySend + Debug> Topic for T {}

/// Subscribers to the six channels, in [`slipstream_schemas::TOPICS`] order.
pub type AllChannels = (
    Subscriber<Ipc, Measurement, ()>,
    Subscriber<Ipc, Truth, ()>,
    Subscriber<Ipc, Estimate, ()>,
    Subscriber<Ipc, Command, ()>,
    Subscriber<Ipc, Timing, ()>,
    Subscriber<Ipc, Log, ()>,
);

/// One process's view of a run: its node and the run's namespace.
pub struct Stack {
    node: Node<Ipc>,
    namespace: String,
    backpressure: BackpressureStrategy,
}

impl Stack {
    /// A node named after the process's role in the run `namespace`, which removes what dead
    /// nodes left in shared memory when it starts and when it ends (the launcher's).
    pub fn new(namespace: &str, role: &str) -> Result<Self> {
        Self::with_config(namespace, role, Config::global_config().clone())
    }

    /// A node for a supervised process (a service or the recorder), which leaves the removal of
    /// dead nodes to its launcher. Were every service to clean up on its way out, one stopped
    /// mid-way (SIGKILL after the grace period) would leave the dead node marked as being
    /// cleaned, and nobody could remove it afterwards.
    pub fn supervised(namespace: &str, role: &str) -> Result<Self> {
        let mut config = Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config.global.service.cleanup_dead_nodes_on_open = false;
        Self::with_config(namespace, role, config)
    }

    fn with_config(namespace: &str, role: &str, config: Config) -> Result<Self> {
        let name = NodeName::new(role).map_err(|e| anyhow!("node name `{role}`: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .create::<Ipc>()
            .map_err(|e| anyhow!("cannot create the iceoryx2 node of `{role}`: {e:?}"))?;
        let stack = Self {
            node,
            namespace: namespace.to_owned(),
            backpressure: BackpressureStrategy::RetryUntilDelivered,
        };
        // iceoryx2 installs its SIGTERM/SIGINT handlers on the first look at the flag; until
        // then a SIGTERM kills the process outright instead of stopping it cleanly.
        let _ = stack.termination_requested();
        Ok(stack)
    }

    fn service_name(&self, topic: &str) -> Result<ServiceName> {
        let name = format!("slipstream/{}{topic}", self.namespace);
        ServiceName::new(&name).map_err(|e| anyhow!("service name `{name}`: {e:?}"))
    }

    fn topic<T: Sample + ZeroCopySend + Debug>(
        &self,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>> {
        self.node
            .service_builder(&self.service_name(T::TOPIC)?)
            .publish_subscribe::<T>()
            .max_publishers(4)
            .max_subscribers(8)
            .subscriber_max_buffer_size(OBSERVER_BUFFER)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open the service of {}: {e:?}", T::TOPIC))
    }

    /// Makes the publishers created from now on drop a sample for a subscriber whose queue is
    /// full instead of waiting for it: in realtime mode a stalled peer must not stall the rest.
    pub fn never_wait_for_subscribers(&mut self) {
        self.backpressure = BackpressureStrategy::DiscardData;
    }

    /// A publisher; by default it waits for a full subscriber rather than dropping a sample.
    pub fn publisher<T: Sample + ZeroCopySend + Debug>(&self) -> Result<Publisher<Ipc, T, ()>> {
        self.topic::<T>()?
            .publisher_builder()
            .backpressure_strategy(self.backpressure)
            .create()
            .map_err(|e| anyhow!("cannot create a publisher on {}: {e:?}", T::TOPIC))
    }

    /// A subscriber to every channel, in [`slipstream_schemas::TOPICS`] order: what the
    /// observer and the recorder read.
    pub fn subscribe_all(&self) -> Result<AllChannels> {
        Ok((
            self.observer_subscriber()?,
            self.observer_subscriber()?,
            self.observer_subscriber()?,
            self.observer_subscriber()?,
            self.observer_subscriber()?,
            self.observer_subscriber()?,
        ))
    }

    /// An observer's subscriber to one channel, with a queue of [`OBSERVER_BUFFER`].
    pub fn observer_subscriber<T: Sample + ZeroCopySend + Debug>(
        &self,
    ) -> Result<Subscriber<Ipc, T, ()>> {
        self.queue::<T>(OBSERVER_BUFFER)
    }

    /// A loop process's subscriber, with a queue of [`BUFFER`].
    pub fn subscriber<T: Sample + ZeroCopySend + Debug>(&self) -> Result<Subscriber<Ipc, T, ()>> {
        self.queue::<T>(BUFFER)
    }

    fn queue<T: Sample + ZeroCopySend + Debug>(
        &self,
        depth: usize,
    ) -> Result<Subscriber<Ipc, T, ()>> {
        self.topic::<T>()?
            .subscriber_builder()
            .buffer_size(depth)
            .create()
            .map_err(|e| anyhow!("cannot create a subscriber on {}: {e:?}", T::TOPIC))
    }

    /// Publishers and subscribers currently connected to a topic.
    pub fn peers<T: Sample + ZeroCopySend + Debug>(&self) -> Result<(usize, usize)> {
        let topic = self.topic::<T>()?;
        let dynamic = topic.dynamic_config();
        Ok((
            dynamic.number_of_publishers(),
            dynamic.number_of_subscribers(),
        ))
    }

    fn event(
        &self,
        wake: Wake,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
        self.node
            .service_builder(&self.service_name(&format!("/wake/{}", wake.name()))?)
            .event()
            .max_notifiers(8)
            .max_listeners(2)
            .open_or_create()
            .map_err(|e| anyhow!("cannot open the wake-up event of {}: {e:?}", wake.name()))
    }

    pub fn notifier(&self, wake: Wake) -> Result<Notifier<Ipc>> {
        self.event(wake)?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a notifier: {e:?}"))
    }

    pub fn listener(&self, wake: Wake) -> Result<Listener<Ipc>> {
        self.event(wake)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("cannot create a listener: {e:?}"))
    }

    /// Listeners waiting on a wake-up event.
    pub fn listeners(&self, wake: Wake) -> Result<usize> {
        Ok(self.event(wake)?.dynamic_config().number_of_listeners())
    }

    /// Whether SIGINT or SIGTERM arrived (iceoryx2 catches them for a clean exit).
    pub fn termination_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

/// Sleeps on a [`Listener`] through a [`WaitSet`], whose epoll timeout is exact to the
/// microsecond; the listener's own timed wait rounds short timeouts up to the kernel tick
/// (4 ms here), which would blow a 1 ms deadline. The listener stays attached to the wait set
/// for the waiter's life: `let waitset = ipc::wait_set()?; let waiter = Waiter::new(&listener,
/// &waitset)?;`.
pub struct Waiter<'a> {
    listener: &'a Listener<Ipc>,
    waitset: &'a WaitSet<Ipc>,
    _guard: WaitSetGuard<'a, 'a, Ipc>,
    /// A wait returned on `ready` and left the wake-up that came with the sample pending.
    left_pending: std::cell::Cell<bool>,
}

/// A wait set for [`Waiter`]. It leaves SIGINT and SIGTERM to the node: a wait set that
/// handled them would consume the termination flag that [`Stack::termination_requested`]
/// reads. A signal still ends its wait (the call is interrupted).
pub fn wait_set() -> Result<WaitSet<Ipc>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| anyhow!("cannot create a wait set: {e:?}"))
}

impl<'a> Waiter<'a> {
    pub fn new(listener: &'a Listener<Ipc>, waitset: &'a WaitSet<Ipc>) -> Result<Self> {
        let guard = waitset
            .attach_notification(listener)
            .map_err(|e| anyhow!("wait set: {e:?}"))?;
        Ok(Self {
            listener,
            waitset,
            _guard: guard,
            left_pending: std::cell::Cell::new(false),
        })
    }

    /// Spins on the listener for up to `spin` (cheap when the peer answers within
    /// microseconds), then blocks up to `timeout`. Returns whether a wake-up arrived; a signal
    /// ends the wait without one (the caller then checks [`Stack::termination_requested`]).
    pub fn wait(&self, spin: Duration, timeout: Duration) -> Result<bool> {
        self.wait_for(spin, timeout, || false)
    }

    /// As [`Waiter::wait`], but while it spins it looks at `ready` (say, whether a subscriber
    /// has samples: a read of shared memory) before the listener (a system call), and returns
    /// as soon as `ready` holds.
    ///
    /// `ready` must cover everything the listener's wake-ups announce. The wake-up that came
    /// with a sample `ready` saw is then left pending — taking it at once would put a system
    /// call between the sample and its handling — and the next wait's first look takes it
    /// and looks at `ready` again instead of returning for a sample already handled (what it
    /// took may include the wake-up of a new sample, which `ready` then sees).
    pub fn wait_for(
        &self,
        spin: Duration,
        timeout: Duration,
        ready: impl Fn() -> bool,
    ) -> Result<bool> {
        let start = Instant::now();
        let mut stale = self.left_pending.replace(false);
        loop {
            if ready() {
                self.left_pending.set(true);
                return Ok(true);
            }
            // Only the first look can take the wake-up of a sample handled before this wait.
            // What it takes may include a new one, whose sample (sent before its wake-up) a
            // second look at `ready` then sees; that wake-up is taken, so none is left pending.
            let first_look_after_a_sample = std::mem::take(&mut stale);
            if self.take()? && (!first_look_after_a_sample || ready()) {
                return Ok(true);
            }
            if start.elapsed() >= spin {
                break;
            }
            // Yield rather than burn the core: on two cores the peer we wait for may need it.
            if YIELD_WHILE_SPINNING.load(std::sync::atomic::Ordering::Relaxed) {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        match self
            .waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
        {
            Ok(_) => self.take(),
            Err(e) => Err(anyhow!("waiting for a wake-up: {e:?}")),
        }
    }

    /// Consumes pending wake-ups; whether there were any.
    fn take(&self) -> Result<bool> {
        match self.listener.try_wait(|_| {}) {
            Ok(n) => Ok(n > 0),
            Err(ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(anyhow!("waiting for a wake-up: {e}")),
        }
    }
}

static YIELD_WHILE_SPINNING: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(true);

/// Whether [`wait`] yields the core while it spins (the default) or spins on it.
pub fn yield_while_spinning(on: bool) {
    YIELD_WHILE_SPINNING.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// Keeps iceoryx2 to errors on stderr (it warns that it runs without a config file).
pub fn quiet() {
    set_log_level(iceoryx2::prelude::LogLevel::Error);
}

/// What one pass over the dead nodes did.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Cleanup {
    /// Dead nodes whose shared memory was removed.
    pub removed: u64,
    /// Dead nodes another process or thread was cleaning at that moment: worth another pass.
    pub busy: u64,
    /// Dead nodes iceoryx2 could not remove (a damaged node, another user's files).
    pub failed: u64,
}

/// Removes what processes killed earlier left in shared memory.
pub fn cleanup_dead_nodes() -> Cleanup {
    let mut cleanup = Cleanup::default();
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(_) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => cleanup.removed += 1,
                Err(NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode)
                | Err(NodeCleanupFailure::Interrupt) => cleanup.busy += 1,
                Err(_) => cleanup.failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    cleanup
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    const SPIN: Duration = Duration::from_micros(200);
    const TIMEOUT: Duration = Duration::from_millis(20);

    /// One process as both ends of a wake-up, as two of the stack's peers are: the node, the
    /// listener and its wait set, and the notifier.
    fn ends(wake: Wake) -> (Stack, Listener<Ipc>, WaitSet<Ipc>, Notify) {
        let namespace = format!("waiter-test-{}", std::process::id());
        let stack = Stack::new(&namespace, "test").unwrap();
        let (listener, waitset) = (stack.listener(wake).unwrap(), wait_set().unwrap());
        let notifier = stack.notifier(wake).unwrap();
        (stack, listener, waitset, notifier)
    }

    /// A sample and its wake-up come, and a wait returns on the sample seen in shared memory,
    /// leaving the wake-up pending; then the sample is handled (`sample` false again).
    fn handle_a_sample(waiter: &Waiter<'_>, notifier: &Notify, sample: &Cell<bool>) {
        sample.set(true);
        notifier.notify().unwrap();
        assert!(waiter.wait_for(SPIN, TIMEOUT, || sample.get()).unwrap());
        sample.set(false);
    }

    #[test]
    fn a_sample_seen_in_shared_memory_leaves_its_wake_up_for_the_next_wait_to_discard() {
        let (_stack, listener, waitset, notifier) = ends(Wake::Estimator);
        let waiter = Waiter::new(&listener, &waitset).unwrap();
        let sample = Cell::new(false);
        handle_a_sample(&waiter, &notifier, &sample);
        // The next wait takes that wake-up at its first look and, nothing new being there,
        // waits on to its timeout instead of returning for a sample already handled.
        let started = Instant::now();
        assert!(!waiter.wait_for(SPIN, TIMEOUT, || sample.get()).unwrap());
        assert!(started.elapsed() >= TIMEOUT, "{:?}", started.elapsed());
        // A wake-up that comes later is one: it ends the wait.
        notifier.notify().unwrap();
        assert!(waiter.wait_for(SPIN, TIMEOUT, || sample.get()).unwrap());
    }

    #[test]
    fn a_sample_that_comes_between_the_first_look_and_its_wake_up_being_taken_is_not_lost() {
        let (_stack, listener, waitset, notifier) = ends(Wake::Controller);
        let waiter = Waiter::new(&listener, &waitset).unwrap();
        let sample = Cell::new(false);
        handle_a_sample(&waiter, &notifier, &sample);
        // No spin (as in realtime): the first look finds nothing, and just then a new sample
        // and its wake-up come; the look's take gets that wake-up with the old one.
        let looks = Cell::new(0);
        let ready = || {
            looks.set(looks.get() + 1);
            if looks.get() == 1 {
                sample.set(true);
                notifier.notify().unwrap();
                return false;
            }
            sample.get()
        };
        let started = Instant::now();
        assert!(waiter.wait_for(Duration::ZERO, TIMEOUT, ready).unwrap());
        assert!(started.elapsed() < TIMEOUT, "{:?}", started.elapsed());
    }

    #[test]
    fn a_wake_up_is_kept_when_no_sample_was_seen_before_it() {
        let (_stack, listener, waitset, notifier) = ends(Wake::Plant);
        let waiter = Waiter::new(&listener, &waitset).unwrap();
        // A wait that ends on the wake-up (nothing seen in shared memory) leaves none pending,
        // so the first look of the next wait counts what it takes.
        notifier.notify().unwrap();
        assert!(waiter.wait(SPIN, TIMEOUT).unwrap());
        notifier.notify().unwrap();
        let started = Instant::now();
        assert!(waiter.wait(SPIN, TIMEOUT).unwrap());
        assert!(started.elapsed() < TIMEOUT, "{:?}", started.elapsed());
    }
}
