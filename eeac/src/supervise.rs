//! Keeping `eeac train`'s actor processes alive: a crashed actor is started
//! again after a backoff, up to a cap, and the launcher hears of each event
//! once.
//!
//! The policy, for every actor slot:
//!
//! - An actor that exits with success is done (it exits 0 when the learner
//!   tells it the run is over) and is not restarted.
//! - One that exits with [`EXIT_REFUSED`] was refused by the learner in a
//!   way a new process would meet again (`eeac_actor::remote::is_refusal`):
//!   it is not restarted either.
//! - One that exits otherwise (a crash, `kill -9`, a refused session) is
//!   restarted after a backoff that doubles from [`FIRST_BACKOFF`] to
//!   [`MAX_BACKOFF`], as long as it has been restarted fewer than
//!   [`MAX_RESTARTS`] times in the last [`RESTART_WINDOW`].
//! - Past the cap the slot is given up: the run continues with the other
//!   actors (the learner leaves a missing actor out of sync updates), and
//!   the launcher stops with an error once no actor is left or pending.
//!
//! The supervisor owns no clock and no process table of its own: `poll`
//! takes the time, and starting a process is the caller's closure, so the
//! policy is tested without processes.

use std::collections::VecDeque;
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// Exit status of `eeac actor` when the learner refused it for good.
pub const EXIT_REFUSED: u8 = 3;

/// Restarts allowed per slot within [`RESTART_WINDOW`].
pub const MAX_RESTARTS: usize = 5;

/// The window of [`MAX_RESTARTS`].
pub const RESTART_WINDOW: Duration = Duration::from_secs(60);

/// Wait before the first restart of a slot.
pub const FIRST_BACKOFF: Duration = Duration::from_millis(500);

/// Longest wait before a restart.
pub const MAX_BACKOFF: Duration = Duration::from_secs(10);

/// Something that happened to an actor slot, for the progress line.
#[derive(Debug, PartialEq)]
pub enum Event {
    /// The actor exited with `status` and is started again after `after`;
    /// `restarts` counts restarts within the window, this one included.
    Restarting {
        /// The actor id.
        id: usize,
        /// How it exited, as the OS says.
        status: String,
        /// Its restarts within [`RESTART_WINDOW`], this one included.
        restarts: usize,
        /// The backoff before the new process starts.
        after: Duration,
    },
    /// The new process is running.
    Restarted {
        /// The actor id.
        id: usize,
    },
    /// The actor could not be started again (`error`); retried after the
    /// next backoff, counted as a restart.
    StartFailed {
        /// The actor id.
        id: usize,
        /// Why.
        error: String,
    },
    /// The learner refused the actor for good ([`EXIT_REFUSED`]): it is
    /// not started again.
    Refused {
        /// The actor id.
        id: usize,
    },
    /// The actor failed again after [`MAX_RESTARTS`] restarts within the
    /// window: it is not started again.
    GaveUp {
        /// The actor id.
        id: usize,
        /// How it exited last.
        status: String,
    },
}

/// What a slot is doing.
#[derive(Debug)]
enum SlotState<C> {
    /// A process is running.
    Running(C),
    /// Waiting to start a process at this time.
    Pending(Instant),
    /// Exited with success: the run is over for it.
    Done,
    /// Past the restart cap.
    GivenUp,
}

/// One actor id's process and restart history.
#[derive(Debug)]
struct Slot<C> {
    state: SlotState<C>,
    /// When it was restarted, within the window.
    restarts: VecDeque<Instant>,
    /// The next backoff.
    backoff: Duration,
}

/// A running child process, as the supervisor sees it (so tests can stand
/// in for real processes).
pub trait Process {
    /// The exit status if it has exited, without waiting.
    fn exited(&mut self) -> std::io::Result<Option<ExitStatus>>;
}

impl Process for Child {
    fn exited(&mut self) -> std::io::Result<Option<ExitStatus>> {
        self.try_wait()
    }
}

/// The actor processes of one launch.
#[derive(Debug)]
pub struct Supervisor<C> {
    slots: Vec<Slot<C>>,
}

impl<C: Process> Supervisor<C> {
    /// Supervises `children`, slot `i` being actor id `i`.
    pub fn new(children: Vec<C>) -> Self {
        let slots = children
            .into_iter()
            .map(|c| Slot { state: SlotState::Running(c), restarts: VecDeque::new(), backoff: FIRST_BACKOFF })
            .collect();
        Supervisor { slots }
    }

    /// Looks at every slot at time `now`: notes exits, starts the pending
    /// restarts that are due with `start(id)`, and returns what happened.
    pub fn poll(
        &mut self,
        now: Instant,
        start: &mut dyn FnMut(usize) -> std::io::Result<C>,
    ) -> std::io::Result<Vec<Event>> {
        let mut events = Vec::new();
        for (id, slot) in self.slots.iter_mut().enumerate() {
            if let SlotState::Running(child) = &mut slot.state
                && let Some(status) = child.exited()?
            {
                if status.success() {
                    slot.state = SlotState::Done;
                } else if status.code() == Some(i32::from(EXIT_REFUSED)) {
                    slot.state = SlotState::GivenUp;
                    events.push(Event::Refused { id });
                } else {
                    slot.schedule(id, now, status.to_string(), &mut events);
                }
            }
            if let SlotState::Pending(at) = slot.state
                && now >= at
            {
                match start(id) {
                    Ok(child) => {
                        slot.state = SlotState::Running(child);
                        events.push(Event::Restarted { id });
                    }
                    Err(e) => {
                        events.push(Event::StartFailed { id, error: e.to_string() });
                        slot.schedule(id, now, format!("not started: {e}"), &mut events);
                    }
                }
            }
        }
        Ok(events)
    }

    /// Whether any actor is running or about to be restarted.
    pub fn any_left(&self) -> bool {
        self.slots.iter().any(|s| matches!(s.state, SlotState::Running(_) | SlotState::Pending(_)))
    }

    /// Slots given up past the restart cap.
    pub fn given_up(&self) -> usize {
        self.slots.iter().filter(|s| matches!(s.state, SlotState::GivenUp)).count()
    }

    /// The processes running now.
    pub fn running(&mut self) -> impl Iterator<Item = &mut C> {
        self.slots.iter_mut().filter_map(|s| match &mut s.state {
            SlotState::Running(c) => Some(c),
            _ => None,
        })
    }

    /// Stops restarting: pending restarts are dropped (for shutdown).
    pub fn stop_restarting(&mut self) {
        for s in &mut self.slots {
            if matches!(s.state, SlotState::Pending(_)) {
                s.state = SlotState::Done;
            }
        }
    }
}

impl<C> Slot<C> {
    /// After a failure at `now`: a restart after the backoff, or giving up
    /// past the cap.
    fn schedule(&mut self, id: usize, now: Instant, status: String, events: &mut Vec<Event>) {
        while self.restarts.front().is_some_and(|t| now.duration_since(*t) >= RESTART_WINDOW) {
            self.restarts.pop_front();
        }
        if self.restarts.len() >= MAX_RESTARTS {
            self.state = SlotState::GivenUp;
            events.push(Event::GaveUp { id, status });
            return;
        }
        self.restarts.push_back(now);
        let after = self.backoff;
        self.backoff = (self.backoff * 2).min(MAX_BACKOFF);
        self.state = SlotState::Pending(now + after);
        events.push(Event::Restarting { id, status, restarts: self.restarts.len(), after });
    }
}

/// The progress-line text of an event.
pub fn describe(event: &Event) -> String {
    match event {
        Event::Restarting { id, status, restarts, after } => format!(
            "actor process {id} exited with {status}; restarting it in {:.1} s (restart {restarts} of at most \
             {MAX_RESTARTS} in {} s)",
            after.as_secs_f64(),
            RESTART_WINDOW.as_secs()
        ),
        Event::Restarted { id } => format!("actor process {id} restarted"),
        Event::Refused { id } => {
            format!("actor process {id} was refused by the learner (its message is above): not restarting it")
        }
        Event::StartFailed { id, error } => format!("actor process {id} could not be started again: {error}"),
        Event::GaveUp { id, status } => format!(
            "actor process {id} exited with {status} after {MAX_RESTARTS} restarts in {} s: not restarting it; \
             the run goes on with the other actors",
            RESTART_WINDOW.as_secs()
        ),
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::process::ExitStatusExt;

    use super::*;

    /// A stand-in process: exits with `code` (a raw wait status) when told.
    #[derive(Debug, Default)]
    struct Fake {
        exit: Option<i32>,
    }

    impl Process for Fake {
        fn exited(&mut self) -> std::io::Result<Option<ExitStatus>> {
            Ok(self.exit.map(ExitStatus::from_raw))
        }
    }

    const KILLED: i32 = 9; // raw status of a process killed by SIGKILL

    fn kill(s: &mut Supervisor<Fake>, id: usize) {
        match &mut s.slots[id].state {
            SlotState::Running(c) => c.exit = Some(KILLED),
            other => panic!("slot {id} is not running: {other:?}"),
        }
    }

    #[test]
    fn a_crashed_actor_is_restarted_after_a_doubling_backoff_and_given_up_past_the_cap() {
        let t0 = Instant::now();
        let mut s = Supervisor::new(vec![Fake::default(), Fake::default()]);
        let mut started = Vec::new();
        let mut start = |id: usize| {
            started.push(id);
            Ok(Fake::default())
        };
        assert_eq!(s.poll(t0, &mut start).expect("poll"), []);
        let mut now = t0;
        let mut expected_backoff = FIRST_BACKOFF;
        for n in 1..=MAX_RESTARTS {
            kill(&mut s, 1);
            let events = s.poll(now, &mut start).expect("poll");
            assert_eq!(events.len(), 1, "{events:?}");
            match &events[0] {
                Event::Restarting { id: 1, restarts, after, .. } => {
                    assert_eq!((*restarts, *after), (n, expected_backoff));
                }
                e => panic!("unexpected {e:?}"),
            }
            // Not before the backoff has passed.
            assert_eq!(s.poll(now + expected_backoff / 2, &mut start).expect("poll"), []);
            now += expected_backoff;
            assert_eq!(s.poll(now, &mut start).expect("poll"), [Event::Restarted { id: 1 }]);
            expected_backoff = (expected_backoff * 2).min(MAX_BACKOFF);
        }
        assert!(now.duration_since(t0) < RESTART_WINDOW, "the test must stay inside one window");
        kill(&mut s, 1);
        let events = s.poll(now, &mut start).expect("poll");
        assert!(matches!(events[..], [Event::GaveUp { id: 1, .. }]), "{events:?}");
        assert!(s.any_left(), "actor 0 still runs");
        assert_eq!(s.given_up(), 1);
        kill(&mut s, 0);
        s.poll(now, &mut start).expect("poll");
        assert_eq!(started, vec![1; MAX_RESTARTS]);
        assert!(s.any_left(), "actor 0 is pending a restart");
    }

    #[test]
    fn restarts_age_out_of_the_window_and_success_is_final() {
        let t0 = Instant::now();
        let mut s = Supervisor::new(vec![Fake::default()]);
        let mut start = |_| Ok(Fake::default());
        let mut now = t0;
        for _ in 0..MAX_RESTARTS {
            kill(&mut s, 0);
            s.poll(now, &mut start).expect("poll");
            now += MAX_BACKOFF;
            s.poll(now, &mut start).expect("poll");
        }
        // A minute after the first restarts, they no longer count.
        now = t0 + RESTART_WINDOW + MAX_BACKOFF * 6;
        kill(&mut s, 0);
        let events = s.poll(now, &mut start).expect("poll");
        assert!(matches!(events[..], [Event::Restarting { restarts: 1, .. }]), "{events:?}");
        now += MAX_BACKOFF;
        s.poll(now, &mut start).expect("poll");
        // Exit 0 is the end of the run for it: no restart.
        match &mut s.slots[0].state {
            SlotState::Running(c) => c.exit = Some(0),
            other => panic!("{other:?}"),
        }
        assert_eq!(s.poll(now, &mut start).expect("poll"), []);
        assert!(!s.any_left());
        assert_eq!(s.given_up(), 0);
    }

    #[test]
    fn a_refused_actor_is_not_restarted() {
        let mut s = Supervisor::new(vec![Fake { exit: Some(i32::from(EXIT_REFUSED) << 8) }]);
        let mut start = |_| -> std::io::Result<Fake> { panic!("a refused actor must not be restarted") };
        let events = s.poll(Instant::now(), &mut start).expect("poll");
        assert_eq!(events, [Event::Refused { id: 0 }]);
        assert!(!s.any_left());
        assert_eq!(s.given_up(), 1);
    }

    #[test]
    fn a_failed_start_is_reported_and_retried() {
        let t0 = Instant::now();
        let mut s = Supervisor::new(vec![Fake::default()]);
        kill(&mut s, 0);
        let mut fail = |_| Err(std::io::Error::other("no such binary"));
        s.poll(t0, &mut fail).expect("poll");
        let events = s.poll(t0 + FIRST_BACKOFF, &mut fail).expect("poll");
        assert!(
            matches!(&events[..], [Event::StartFailed { id: 0, .. }, Event::Restarting { restarts: 2, .. }]),
            "{events:?}"
        );
        assert!(describe(&events[0]).contains("no such binary"));
        let mut ok = |_| Ok(Fake::default());
        let events = s.poll(t0 + FIRST_BACKOFF * 3, &mut ok).expect("poll");
        assert_eq!(events, [Event::Restarted { id: 0 }]);
    }
}
