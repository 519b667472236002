//! Parameter broadcast latency, for `eeac bench`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use eeac_common::nn::POLICY_NUM_PARAMS;
use eeac_common::obs_norm::ObsNormalizer;
use eeac_common::rollout::PolicySnapshot;

use crate::{ActorPlane, LearnerPlane, Params, Result};

/// Publishes `versions` parameter versions to `subscribers` actor planes
/// (each on its own thread, asleep on the event listener as an actor is
/// between updates) and returns every delivery's latency: from just before
/// the learner's send to the moment a subscriber holds the checked
/// snapshot. The next version goes out once every subscriber has the last
/// one (the publisher sleeps meanwhile), plus a 1 ms pause so that all of
/// them are asleep again.
pub fn broadcast_latency(subscribers: usize, versions: u64) -> Result<Vec<Duration>> {
    let learner = LearnerPlane::create(&format!("bench-broadcast-{}", std::process::id()))?;
    let planes =
        (0..subscribers as u32).map(|id| ActorPlane::open(learner.names(), id, 64)).collect::<Result<Vec<_>>>()?;
    learner.tend()?;
    let sent: Arc<Mutex<Vec<Option<Instant>>>> = Arc::new(Mutex::new(vec![None; versions as usize + 1]));
    let delivered = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let threads: Vec<_> = planes
        .into_iter()
        .map(|plane| {
            let (sent, delivered, stop) = (sent.clone(), delivered.clone(), stop.clone());
            std::thread::spawn(move || -> Result<Vec<Duration>> {
                let mut latencies = Vec::new();
                while !stop.load(Ordering::SeqCst) {
                    if let Some(Params::Version(s)) = plane.next_params(Duration::from_millis(100))? {
                        let at = Instant::now();
                        let t0 = sent.lock().expect("no panics while holding the send times")[s.version as usize];
                        if let Some(t0) = t0 {
                            latencies.push(at - t0);
                        }
                        delivered.fetch_add(1, Ordering::SeqCst);
                    }
                }
                Ok(latencies)
            })
        })
        .collect();
    let mut snapshot = PolicySnapshot {
        version: 0,
        policy_params: (0..POLICY_NUM_PARAMS).map(|k| k as f32 * 1e-4).collect(),
        obs_norm: ObsNormalizer::new(true, eeac_common::observation::BASE_OBS_DIM),
    };
    let outcome = rounds(versions, subscribers, &delivered, |v| {
        snapshot.version = v;
        sent.lock().expect("no panics while holding the send times")[v as usize] = Some(Instant::now());
        learner.publish(&snapshot, false)
    });
    stop.store(true, Ordering::SeqCst);
    let mut all = Vec::new();
    for t in threads {
        all.extend(t.join().expect("subscriber thread")?);
    }
    outcome?;
    Ok(all)
}

/// The publisher's side of both measurements: version after version, a
/// 1 ms pause so every subscriber is asleep, `send`, then a wait (at most
/// 5 s) until `delivered` counts every subscriber's copy.
fn rounds<E>(
    versions: u64,
    subscribers: usize,
    delivered: &AtomicU64,
    mut send: impl FnMut(u64) -> std::result::Result<(), E>,
) -> std::result::Result<(), E> {
    for v in 1..=versions {
        std::thread::sleep(Duration::from_millis(1));
        send(v)?;
        let deadline = Instant::now() + Duration::from_secs(5);
        // Sleep, not spin: a waking publisher would take CPU from the
        // subscribers being measured.
        while delivered.load(Ordering::SeqCst) < v * subscribers as u64 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    Ok(())
}

/// The operating system's own floor for [`broadcast_latency`]: the same
/// protocol with a bare Unix datagram socket per subscriber (the kernel
/// mechanism under iceoryx2's events) and no payload, so the difference
/// between the two is what the shared-memory plane adds.
pub fn os_wake_latency(subscribers: usize, versions: u64) -> std::io::Result<Vec<Duration>> {
    use std::os::unix::net::UnixDatagram;
    let sent: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let delivered = Arc::new(AtomicU64::new(0));
    let mut senders = Vec::new();
    let mut threads = Vec::new();
    for _ in 0..subscribers {
        let (tx, rx) = UnixDatagram::pair()?;
        rx.set_read_timeout(Some(Duration::from_millis(100)))?;
        senders.push(tx);
        let (sent, delivered) = (sent.clone(), delivered.clone());
        threads.push(std::thread::spawn(move || {
            let mut latencies = Vec::new();
            let mut byte = [0u8; 1];
            loop {
                match rx.recv(&mut byte) {
                    Ok(_) if byte[0] == 0 => return latencies,
                    Ok(_) => {
                        let at = Instant::now();
                        if let Some(t0) = *sent.lock().expect("no panics while holding the send time") {
                            latencies.push(at - t0);
                        }
                        delivered.fetch_add(1, Ordering::SeqCst);
                    }
                    Err(_) => {}
                }
            }
        }));
    }
    let outcome = rounds(versions, subscribers, &delivered, |_| {
        *sent.lock().expect("no panics while holding the send time") = Some(Instant::now());
        senders.iter().try_for_each(|s| s.send(&[1]).map(|_| ()))
    });
    for s in &senders {
        s.send(&[0])?;
    }
    let latencies = threads.into_iter().flat_map(|t| t.join().expect("subscriber thread")).collect();
    outcome?;
    Ok(latencies)
}

/// The `q` quantile (0 < q <= 1) of `values`, sorted in place.
pub fn quantile(values: &mut [Duration], q: f64) -> Option<Duration> {
    values.sort_unstable();
    let n = values.len();
    (n > 0).then(|| values[((n as f64 * q).ceil() as usize).clamp(1, n) - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_subscriber_gets_every_version_once() {
        let latencies = broadcast_latency(3, 5).expect("broadcast");
        assert_eq!(latencies.len(), 15);
        assert!(latencies.iter().all(|d| *d < Duration::from_secs(5)));
        assert_eq!(os_wake_latency(3, 5).expect("sockets").len(), 15);
    }

    #[test]
    fn quantiles_pick_the_nearest_rank() {
        let mut v: Vec<Duration> = (1..=100).rev().map(Duration::from_micros).collect();
        assert_eq!(quantile(&mut v, 0.5), Some(Duration::from_micros(50)));
        assert_eq!(quantile(&mut v, 0.99), Some(Duration::from_micros(99)));
        assert_eq!(quantile(&mut v, 1.0), Some(Duration::from_micros(100)));
        assert_eq!(quantile(&mut [], 0.5), None);
    }
}
