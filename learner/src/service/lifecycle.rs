//! The two ends of a served run: waiting for the actors before training
//! (elastic start) and lingering after it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use eeac_common::Config;

use super::{ServiceOptions, Shared};

/// Keeps the finished service answering (see [`super::serve`]): for
/// `options.linger`, and while `WatchCheckpoints` streams are open for at
/// most `options.follower_wait`. An interrupt that arrives now (`stop` set
/// when it was not, `was_stopped`) ends the wait.
pub(super) fn linger(shared: &Shared, options: &ServiceOptions, stop: &AtomicBool, was_stopped: bool) {
    let ended = Instant::now();
    let mut told = false;
    loop {
        let elapsed = ended.elapsed();
        let followers = shared.followers.load(Ordering::SeqCst);
        let lingering = elapsed < options.linger;
        let waiting = followers > 0 && elapsed < options.follower_wait;
        if !(lingering || waiting) || (!was_stopped && stop.load(Ordering::SeqCst)) {
            return;
        }
        if waiting && !lingering && !told {
            told = true;
            tracing::info!(
                "waiting up to {:.0} s for {followers} checkpoint followers to finish",
                options.follower_wait.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until the planned actors have joined, so that the first batch
/// already has every actor's chunk; or, elastically, until
/// `run.start_deadline_s` has passed with at least `run.min_actors` present
/// (a resumed run whose actor died, an actor that never came). Logs what it
/// waits for every few seconds, and records in the status how many actors
/// training started with.
pub(super) fn wait_for_actors(shared: &Shared, config: &Config, stop: &AtomicBool) {
    let (wanted, least) = (config.run.actors, config.run.min_actors);
    let deadline = Duration::from_secs_f64(config.run.start_deadline_s);
    let started = Instant::now();
    let mut last_said = started;
    let present = loop {
        let present = shared.state().actors.values().filter(|a| a.connected).count();
        let waited = started.elapsed();
        if present >= wanted || stop.load(Ordering::SeqCst) {
            break present;
        }
        if waited >= deadline && present >= least {
            tracing::warn!(
                "starting with {present} of {wanted} actors after {:.0} s (run.start_deadline_s); late actors join \
                 at the next update; a sync run that does not keep its full actor count is not bit-reproducible",
                waited.as_secs_f64()
            );
            break present;
        }
        if last_said.elapsed() >= Duration::from_secs(10) {
            last_said = Instant::now();
            if waited < deadline {
                tracing::info!(
                    "waiting for actors: {present} of {wanted} joined; starting with at least {least} in {:.0} s",
                    (deadline - waited).as_secs_f64()
                );
            } else {
                tracing::warn!(
                    "waiting for actors: {present} of {wanted} joined, fewer than run.min_actors = {least}; \
                     training starts when {least} are present"
                );
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut s = shared.state();
    s.started_with_actors = present;
    s.phase = "training";
}
