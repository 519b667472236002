//! Prometheus metrics of a serving learner (`eeac learner
//! --metrics-listen ADDR`): a plain HTTP/1.1 endpoint, `GET /metrics`, in
//! the OpenMetrics text format (prometheus-client).
//!
//! Every scrape reads the service's state at that moment into a
//! [`Snapshot`] and encodes it, so the numbers are exactly those `GetStatus`
//! reports; only the update-duration histogram accumulates between scrapes.
//! Names carry the `eeac_` prefix and their units:
//!
//! | metric | kind | what |
//! |---|---|---|
//! | `eeac_env_steps_total` | counter | environment steps trained on |
//! | `eeac_collected_steps_total` | counter | environment steps received since the learner started |
//! | `eeac_steps_per_second` | gauge | trained environment steps per second |
//! | `eeac_updates_total` | counter | PPO updates |
//! | `eeac_policy_version` | gauge | the current parameter version |
//! | `eeac_connected_actors` | gauge | actors connected and heard from recently |
//! | `eeac_registered_actors` | gauge | actors that have registered |
//! | `eeac_policy_lag` | gauge, `stat` = min, mean, max | versions between a chunk's policy and the update that used it, last update |
//! | `eeac_refused_chunks_total` | counter, `reason` | chunks refused at the edge |
//! | `eeac_dropped_chunks_total` | counter | valid chunks dropped (stale, late, overwritten in shared memory) |
//! | `eeac_checkpoint_step` | gauge | step of the newest checkpoint |
//! | `eeac_checkpoint_age_seconds` | gauge | age of the newest checkpoint file (absent before the first) |
//! | `eeac_update_duration_seconds` | histogram | wall time of one PPO update |
//! | `eeac_phase` | gauge, `phase` | 1 for the current phase |
//! | `eeac_write_failures_total` | counter | failed write attempts of the run's files (checkpoints, `progress.csv`, TensorBoard) |
//! | `eeac_write_failures_in_a_row` | gauge | the longest current run of failed attempts of one file (the learner stops at `run.max_write_failures`) |

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::{Method, Request, Response, StatusCode};
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// The path metrics are served at.
pub const METRICS_PATH: &str = "/metrics";

/// The content type of the OpenMetrics text format.
const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// The service's state at one scrape.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Snapshot {
    /// Environment steps trained on.
    pub env_steps: u64,
    /// Environment steps received since the learner started.
    pub collected_steps: u64,
    /// Trained environment steps per second.
    pub steps_per_s: f64,
    /// PPO updates.
    pub updates: u64,
    /// Current parameter version.
    pub policy_version: u64,
    /// Actors connected and heard from recently.
    pub connected_actors: u64,
    /// Actors that have registered.
    pub registered_actors: u64,
    /// Policy lag of the last update's chunks: min, mean, max.
    pub lag: (u64, f64, u64),
    /// Refused chunks by reason.
    pub refused: Vec<(String, u64)>,
    /// Valid chunks dropped.
    pub dropped: u64,
    /// Step of the newest checkpoint.
    pub checkpoint_step: u64,
    /// Age of the newest checkpoint file, s (`None`: none yet).
    pub checkpoint_age_s: Option<f64>,
    /// The phase (`waiting_for_actors`, `training`, ...).
    pub phase: String,
    /// Failed write attempts of the run's files.
    pub write_failures: u64,
    /// The longest current run of failed attempts of one file.
    pub write_failures_in_a_row: u32,
}

/// What accumulates between scrapes.
#[derive(Clone, Debug)]
pub struct Metrics {
    update_seconds: Histogram,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

/// A float gauge.
type FloatGauge = Gauge<f64, AtomicU64>;

fn counter(v: u64) -> Counter {
    let c = Counter::default();
    c.inc_by(v);
    c
}

fn gauge(v: f64) -> FloatGauge {
    let g = FloatGauge::default();
    g.set(v);
    g
}

impl Metrics {
    /// Empty metrics; update durations in buckets from 1 ms to ~33 s
    /// (doubling).
    pub fn new() -> Metrics {
        Metrics { update_seconds: Histogram::new(exponential_buckets(0.001, 2.0, 16)) }
    }

    /// Records one update's wall time, s.
    pub fn observe_update(&self, seconds: f64) {
        if seconds.is_finite() && seconds >= 0.0 {
            self.update_seconds.observe(seconds);
        }
    }

    /// The OpenMetrics text of `s` and the accumulated histogram.
    pub fn render(&self, s: &Snapshot) -> String {
        let mut r = Registry::with_prefix("eeac");
        r.register("env_steps", "Environment steps trained on", counter(s.env_steps));
        r.register(
            "collected_steps",
            "Environment steps received since the learner started",
            counter(s.collected_steps),
        );
        r.register("steps_per_second", "Trained environment steps per second", gauge(s.steps_per_s));
        r.register("updates", "PPO updates", counter(s.updates));
        r.register("policy_version", "Current parameter version", gauge(s.policy_version as f64));
        r.register("connected_actors", "Actors connected and heard from recently", gauge(s.connected_actors as f64));
        r.register("registered_actors", "Actors that have registered", gauge(s.registered_actors as f64));
        let lag = Family::<Vec<(&'static str, &'static str)>, FloatGauge>::default();
        for (stat, v) in [("min", s.lag.0 as f64), ("mean", s.lag.1), ("max", s.lag.2 as f64)] {
            lag.get_or_create(&vec![("stat", stat)]).set(v);
        }
        r.register("policy_lag", "Versions between a chunk's policy and the update that used it (last update)", lag);
        let refused = Family::<Vec<(&'static str, String)>, Counter>::default();
        for (reason, n) in &s.refused {
            refused.get_or_create(&vec![("reason", reason.clone())]).inc_by(*n);
        }
        r.register("refused_chunks", "Chunks refused at the edge, by reason", refused);
        r.register("dropped_chunks", "Valid chunks dropped (stale, late, overwritten)", counter(s.dropped));
        r.register("checkpoint_step", "Step of the newest checkpoint", gauge(s.checkpoint_step as f64));
        if let Some(age) = s.checkpoint_age_s {
            r.register("checkpoint_age_seconds", "Age of the newest checkpoint file", gauge(age));
        }
        r.register("update_duration_seconds", "Wall time of one PPO update", self.update_seconds.clone());
        let phase = Family::<Vec<(&'static str, String)>, FloatGauge>::default();
        phase.get_or_create(&vec![("phase", s.phase.clone())]).set(1.0);
        r.register("phase", "1 for the learner's current phase", phase);
        r.register("write_failures", "Failed write attempts of the run's files", counter(s.write_failures));
        r.register(
            "write_failures_in_a_row",
            "The longest current run of failed write attempts of one run file",
            gauge(f64::from(s.write_failures_in_a_row)),
        );
        let mut text = String::new();
        // Writing into a String cannot fail.
        let _ = encode(&mut text, &r);
        text
    }
}

/// Answers one HTTP request: `GET /metrics` with the text of `render`,
/// 404 for another path, 405 for another method.
fn respond(request: &Request<Incoming>, render: &dyn Fn() -> String) -> Response<Full<Bytes>> {
    let (status, content_type, body) = if request.uri().path() != METRICS_PATH {
        (StatusCode::NOT_FOUND, "text/plain; charset=utf-8", format!("not found: try {METRICS_PATH}\n"))
    } else if request.method() != Method::GET && request.method() != Method::HEAD {
        (StatusCode::METHOD_NOT_ALLOWED, "text/plain; charset=utf-8", "use GET\n".to_owned())
    } else {
        (StatusCode::OK, CONTENT_TYPE, render())
    };
    let mut response = Response::new(Full::new(Bytes::from(body)));
    *response.status_mut() = status;
    if let Ok(v) = hyper::header::HeaderValue::from_str(content_type) {
        response.headers_mut().insert(hyper::header::CONTENT_TYPE, v);
    }
    response
}

/// How many connections the endpoint keeps open at once, and for how long
/// each: the port shares the learner's file descriptors with the gRPC
/// server, so idle or slow clients must not pile up.
#[derive(Clone, Copy, Debug)]
pub struct EndpointLimits {
    /// Open connections at most; one more is closed as soon as it is
    /// accepted.
    pub connections: usize,
    /// A connection is closed this long after it was accepted, whatever it
    /// is doing (a scrape takes milliseconds).
    pub lifetime: std::time::Duration,
}

impl Default for EndpointLimits {
    /// 16 connections, 10 s each: a few scrapers and a curl or two.
    fn default() -> Self {
        EndpointLimits { connections: 16, lifetime: std::time::Duration::from_secs(10) }
    }
}

/// Serves `GET /metrics` on `listener` until `shutdown` resolves, within
/// `limits`.
pub async fn serve(
    listener: tokio::net::TcpListener,
    render: Arc<dyn Fn() -> String + Send + Sync>,
    limits: EndpointLimits,
    shutdown: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(shutdown);
    let open = Arc::new(tokio::sync::Semaphore::new(limits.connections));
    loop {
        tokio::select! {
            accepted = listener.accept() => {
                let stream = match accepted {
                    Ok((stream, _)) => stream,
                    Err(e) => {
                        tracing::warn!("metrics endpoint: cannot accept a connection: {e}");
                        continue;
                    }
                };
                let Ok(permit) = open.clone().try_acquire_owned() else {
                    tracing::debug!("metrics endpoint: {} connections open, closing a new one", limits.connections);
                    drop(stream);
                    continue;
                };
                let render = render.clone();
                tokio::spawn(async move {
                    let _permit = permit;
                    let service = hyper::service::service_fn(move |request: Request<Incoming>| {
                        let response = respond(&request, &*render);
                        async move { Ok::<_, Infallible>(response) }
                    });
                    let io = hyper_util::rt::TokioIo::new(stream);
                    let connection = hyper::server::conn::http1::Builder::new().serve_connection(io, service);
                    match tokio::time::timeout(limits.lifetime, connection).await {
                        Ok(Err(e)) => tracing::debug!("metrics endpoint: {e}"),
                        Err(_) => tracing::debug!("metrics endpoint: a connection outlived {:?}", limits.lifetime),
                        Ok(Ok(())) => {}
                    }
                });
            }
            () = &mut shutdown => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_renders_every_metric_with_its_value() {
        let m = Metrics::new();
        m.observe_update(0.003);
        m.observe_update(0.5);
        m.observe_update(f64::NAN);
        let s = Snapshot {
            env_steps: 4000,
            collected_steps: 4500,
            steps_per_s: 1234.5,
            updates: 4,
            policy_version: 4,
            connected_actors: 2,
            registered_actors: 3,
            lag: (0, 0.5, 1),
            refused: vec![("bad_shape".into(), 2), ("non_finite".into(), 1)],
            dropped: 7,
            checkpoint_step: 2000,
            checkpoint_age_s: Some(1.5),
            phase: "training".into(),
            write_failures: 5,
            write_failures_in_a_row: 2,
        };
        let text = m.render(&s);
        for line in [
            "eeac_env_steps_total 4000",
            "eeac_collected_steps_total 4500",
            "eeac_steps_per_second 1234.5",
            "eeac_updates_total 4",
            "eeac_policy_version 4.0",
            "eeac_connected_actors 2.0",
            "eeac_registered_actors 3.0",
            "eeac_policy_lag{stat=\"mean\"} 0.5",
            "eeac_policy_lag{stat=\"max\"} 1.0",
            "eeac_refused_chunks_total{reason=\"bad_shape\"} 2",
            "eeac_refused_chunks_total{reason=\"non_finite\"} 1",
            "eeac_dropped_chunks_total 7",
            "eeac_checkpoint_step 2000.0",
            "eeac_checkpoint_age_seconds 1.5",
            "eeac_update_duration_seconds_count 2",
            "eeac_update_duration_seconds_bucket{le=\"0.004\"} 1",
            "eeac_update_duration_seconds_bucket{le=\"0.512\"} 2",
            "eeac_phase{phase=\"training\"} 1.0",
            "eeac_write_failures_total 5",
            "eeac_write_failures_in_a_row 2.0",
        ] {
            assert!(text.lines().any(|l| l == line), "no line `{line}` in\n{text}");
        }
        assert!(text.contains("eeac_update_duration_seconds_sum 0.503"), "{text}");
        // No checkpoint yet: no age at all rather than a made-up one.
        let text = m.render(&Snapshot { checkpoint_age_s: None, ..s });
        assert!(!text.contains("eeac_checkpoint_age_seconds"), "{text}");
        assert!(text.trim_end().ends_with("# EOF"), "{text}");
    }

    /// A plain HTTP/1.1 `GET /metrics` on a fresh connection to `addr`;
    /// the response, or the error.
    fn scrape(addr: std::net::SocketAddr) -> std::io::Result<String> {
        use std::io::{Read, Write};
        let mut c = std::net::TcpStream::connect(addr)?;
        c.set_read_timeout(Some(std::time::Duration::from_secs(5)))?;
        c.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\nconnection: close\r\n\r\n")?;
        let mut text = String::new();
        c.read_to_string(&mut text)?;
        Ok(text)
    }

    /// Whether the server closed `c` (a read returns end of file or an
    /// error within `within`) rather than keeping it open.
    fn closed_by_server(c: &mut std::net::TcpStream, within: std::time::Duration) -> bool {
        use std::io::Read;
        c.set_read_timeout(Some(within)).expect("timeout");
        let mut byte = [0u8; 1];
        match c.read(&mut byte) {
            Ok(0) => true,
            Ok(_) => false,
            Err(e) => !matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut),
        }
    }

    #[test]
    fn the_endpoint_caps_open_connections_and_closes_old_ones() {
        let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().expect("rt");
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = listener.local_addr().expect("address");
        listener.set_nonblocking(true).expect("nonblocking");
        let limits = EndpointLimits { connections: 4, lifetime: std::time::Duration::from_millis(800) };
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        runtime.spawn(async move {
            let listener = tokio::net::TcpListener::from_std(listener).expect("tokio listener");
            serve(listener, Arc::new(|| "eeac_up 1\n".to_owned()), limits, async {
                let _ = stopped.await;
            })
            .await;
        });
        assert!(scrape(addr).expect("scrape").contains("eeac_up 1"));
        // Four idle connections fill the endpoint: a fifth is closed at once
        // and a scrape gets no answer ...
        let mut idle: Vec<_> = (0..4).map(|_| std::net::TcpStream::connect(addr).expect("connect")).collect();
        std::thread::sleep(std::time::Duration::from_millis(100));
        let mut fifth = std::net::TcpStream::connect(addr).expect("the kernel accepts it");
        assert!(closed_by_server(&mut fifth, std::time::Duration::from_millis(500)), "a fifth connection stayed open");
        assert!(scrape(addr).map_or(true, |t| !t.contains("eeac_up")), "answered beyond the cap");
        // ... until the idle ones reach their lifetime and are closed.
        for c in &mut idle {
            assert!(closed_by_server(c, std::time::Duration::from_secs(3)), "an idle connection outlived its lifetime");
        }
        assert!(scrape(addr).expect("scrape after").contains("eeac_up 1"));
        // Dropping the idle connections frees the slots as well.
        let idle: Vec<_> = (0..4).map(|_| std::net::TcpStream::connect(addr).expect("connect")).collect();
        std::thread::sleep(std::time::Duration::from_millis(100));
        drop(idle);
        std::thread::sleep(std::time::Duration::from_millis(100));
        assert!(scrape(addr).expect("scrape after closing").contains("eeac_up 1"));
        let _ = stop.send(());
    }
}
