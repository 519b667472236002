//! What running on a cluster relies on, with real processes: TLS and
//! mutual TLS between the learner and its actors and clients, the
//! plaintext health-only port for probes, `--resume-if-any` for restarted
//! learners, and `deploy/eeac-restartable`'s exit status on SIGTERM.
//! Certificates are made here at run time with rcgen.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;

use rcgen::{BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair};

use crate::grpc::{Proc, SMALL, exits_within, start_learner, wait_for};
use crate::{eeac, run, scratch, stderr, stdout};

/// A CA's certificate file and the means to sign with it.
struct Ca {
    cert: PathBuf,
    issuer: Issuer<'static, KeyPair>,
}

/// Makes a CA named `name` in `dir`.
fn make_ca(dir: &Path, name: &str) -> Ca {
    let mut params = CertificateParams::new(Vec::<String>::new()).expect("params");
    params.distinguished_name.push(DnType::CommonName, format!("eeac test CA {name}"));
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let key = KeyPair::generate().expect("key");
    let cert = params.self_signed(&key).expect("self-signed CA");
    let path = dir.join(format!("{name}-ca.pem"));
    std::fs::write(&path, cert.pem()).expect("write CA");
    Ca { cert: path, issuer: Issuer::new(params, key) }
}

/// A certificate and key signed by `ca` for `names`, as (cert, key) files.
fn make_cert(dir: &Path, ca: &Ca, file: &str, names: &[&str], usage: ExtendedKeyUsagePurpose) -> (PathBuf, PathBuf) {
    let mut params = CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()).expect("params");
    params.distinguished_name.push(DnType::CommonName, file);
    params.extended_key_usages = vec![usage];
    let key = KeyPair::generate().expect("key");
    let cert = params.signed_by(&key, &ca.issuer).expect("signed");
    let (c, k) = (dir.join(format!("{file}.pem")), dir.join(format!("{file}-key.pem")));
    std::fs::write(&c, cert.pem()).expect("write cert");
    std::fs::write(&k, key.serialize_pem()).expect("write key");
    (c, k)
}

/// Everything a TLS test needs: a CA with a learner and a client
/// certificate, and a second CA the learner does not trust.
struct Pki {
    ca: PathBuf,
    server: (PathBuf, PathBuf),
    client: (PathBuf, PathBuf),
    other_ca: PathBuf,
    other_client: (PathBuf, PathBuf),
}

fn pki(dir: &Path) -> Pki {
    let ca = make_ca(dir, "main");
    let other = make_ca(dir, "other");
    Pki {
        server: make_cert(dir, &ca, "learner", &["127.0.0.1", "localhost"], ExtendedKeyUsagePurpose::ServerAuth),
        client: make_cert(dir, &ca, "actor", &["actor"], ExtendedKeyUsagePurpose::ClientAuth),
        other_client: make_cert(dir, &other, "stranger", &["stranger"], ExtendedKeyUsagePurpose::ClientAuth),
        ca: ca.cert,
        other_ca: other.cert,
    }
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A port that was free a moment ago.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

/// `eeac status --json` with extra flags; the output.
fn status_with(url: &str, flags: &[&str]) -> std::process::Output {
    eeac().args(["status", "--json", "--learner", url]).args(flags).output().expect("status runs")
}

#[test]
fn tls_run_with_two_actors_and_refusals_under_mutual_tls() {
    let dir = scratch("tls");
    let p = pki(&dir);
    let health = free_port();
    let health_addr = format!("127.0.0.1:{health}");
    let (mut learner, url) = start_learner(
        &dir,
        4000,
        &[
            "--tls-cert",
            s(&p.server.0),
            "--tls-key",
            s(&p.server.1),
            "--tls-ca",
            s(&p.ca),
            "--auth-token",
            "sesame",
            "--health-listen",
            &health_addr,
        ],
    );
    let https = url.replace("http://", "https://");
    let client = ["--tls-ca", s(&p.ca), "--tls-cert", s(&p.client.0), "--tls-key", s(&p.client.1)];

    // The probe port answers in plaintext and without a token.
    let out = run(&["health", "--learner", &format!("http://{health_addr}")]);
    assert!(out.status.success() && stdout(&out).trim() == "serving", "{}", stderr(&out));

    // A good client: the CA, its certificate and the token.
    let ok = status_with(&https, &[&client[..], &["--auth-token", "sesame"]].concat());
    assert!(ok.status.success(), "{}", stderr(&ok));
    let s0: serde_json::Value = serde_json::from_str(stdout(&ok).trim()).expect("status JSON");
    assert_eq!(s0["phase"], "waiting_for_actors");

    // Refused: plaintext to the TLS port; the wrong CA; no client
    // certificate; a certificate of another CA; and TLS flags with an http
    // URL (a flag error, before any connection).
    // Each refusal says what to fix.
    let refusals: [(&str, Vec<&str>, &str, &str); 5] = [
        ("plaintext", vec!["--auth-token", "sesame"], &url, "use an https:// URL"),
        (
            "wrong CA",
            vec!["--tls-ca", s(&p.other_ca), "--tls-cert", s(&p.client.0), "--tls-key", s(&p.client.1)],
            &https,
            "UnknownIssuer",
        ),
        ("no client certificate", vec!["--tls-ca", s(&p.ca), "--auth-token", "sesame"], &https, "--tls-cert"),
        (
            "stranger's certificate",
            vec!["--tls-ca", s(&p.ca), "--tls-cert", s(&p.other_client.0), "--tls-key", s(&p.other_client.1)],
            &https,
            "--tls-cert",
        ),
        ("TLS flags with http://", vec!["--tls-ca", s(&p.ca)], &url, "use an https:// URL"),
    ];
    for (what, flags, target, says) in refusals {
        let out = status_with(target, &flags);
        assert!(!out.status.success(), "{what}: a refused client got an answer: {}", stdout(&out));
        assert!(stderr(&out).contains(says), "{what}: {}", stderr(&out));
    }
    // The right certificate but no token: TLS does not replace the token.
    let out = status_with(&https, &client);
    assert!(!out.status.success() && stderr(&out).contains("auth token"), "{}", stderr(&out));

    // Two actors over mutual TLS train the run to its end.
    let actors: Vec<Proc> = (0..2)
        .map(|id| {
            Proc(
                eeac()
                    .args(["actor", "--learner", &https, "--transport", "grpc", "--id", &id.to_string(), "--quiet"])
                    .args(client)
                    .args(["--auth-token", "sesame"])
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .expect("actor starts"),
            )
        })
        .collect();
    assert!(exits_within(&mut learner, 120), "the TLS learner failed");
    for mut a in actors {
        assert!(exits_within(&mut a, 30), "a TLS actor failed");
    }
    assert!(dir.join("run/checkpoints/step-000004000.safetensors").exists(), "final checkpoint");
}

#[test]
fn unusable_tls_files_are_refused_before_the_port_opens() {
    let dir = scratch("tls-bad");
    let junk = dir.join("junk.pem");
    std::fs::write(&junk, "not a certificate").expect("write");
    std::fs::write(dir.join("small.toml"), SMALL).expect("write config");
    let out = run(&[
        "learner",
        "--listen",
        "127.0.0.1:0",
        "--config",
        s(&dir.join("small.toml")),
        "--out",
        s(&dir.join("run")),
        "--tls-cert",
        s(&junk),
        "--tls-key",
        s(&junk),
    ]);
    assert!(!out.status.success(), "a learner started with junk TLS files");
    assert!(stderr(&out).contains("is not a PEM file"), "{}", stderr(&out));
    assert!(!stdout(&out).contains("listening on"), "{}", stdout(&out));
    let out = run(&["learner", "--tls-key", s(&junk)]);
    assert!(!out.status.success() && stderr(&out).contains("--tls-cert"), "{}", stderr(&out));
}

/// Starts `eeac learner` through `deploy/eeac-restartable`, `eeac` on its
/// PATH, with stderr piped; returns it and its first stdout line.
fn restartable_learner(dir: &Path, extra: &[&str]) -> (Proc, String) {
    let wrapper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/eeac-restartable");
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_eeac")).parent().expect("bin dir").to_owned();
    let path = format!("{}:{}", bin_dir.display(), std::env::var("PATH").unwrap_or_default());
    let mut child = std::process::Command::new(wrapper)
        .env("PATH", path)
        .args(["learner", "--listen", "127.0.0.1:0", "--config", s(&dir.join("small.toml")), "--out"])
        .arg(dir.join("run"))
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("wrapper starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("first line");
    (Proc(child), line)
}

#[test]
fn a_stopped_learner_reports_143_and_resumes_when_restarted() {
    let dir = scratch("restartable");
    std::fs::write(dir.join("small.toml"), SMALL).expect("write config");
    // First start: nothing to resume, so it starts the run; SIGTERM makes
    // eeac write a checkpoint and exit 0, which the wrapper reports as 143.
    let (mut first, line) = restartable_learner(&dir, &["--resume-if-any"]);
    assert!(line.starts_with("listening on "), "{line:?}");
    crate::grpc::signal(first.0.id(), "TERM");
    let status = first.0.wait().expect("wrapper exits");
    assert_eq!(status.code(), Some(143), "the wrapper must report a stop as 143");
    let ckpt = dir.join("run/checkpoints/step-000000000.safetensors");
    assert!(ckpt.exists(), "the stopped learner wrote no checkpoint");

    // Restarted with the same flags: it resumes from that checkpoint.
    let (mut second, line) = restartable_learner(&dir, &["--resume-if-any", "--quiet"]);
    assert!(line.starts_with("listening on "), "{line:?}");
    let url = format!("http://{}", line.trim().trim_start_matches("listening on "));
    wait_for("the resumed learner's status", || {
        let out = status_with(&url, &[]);
        out.status.success() && stdout(&out).contains("waiting_for_actors")
    });
    // SIGTERM, not SIGINT: a shell started with SIGINT ignored (any
    // background job of a non-interactive shell, e.g. a CI step run with
    // `&`) cannot trap it, so the wrapper would never pass it on.
    crate::grpc::signal(second.0.id(), "TERM");
    assert_eq!(second.0.wait().expect("wrapper exits").code(), Some(143));
    let mut err = String::new();
    std::io::Read::read_to_string(&mut second.0.stderr.take().expect("stderr"), &mut err).expect("stderr");
    assert!(err.contains("resuming from") && err.contains("step-000000000"), "{err}");

    // Other flags than the run's: refused, nothing changes.
    std::fs::write(dir.join("other.toml"), SMALL.replace("num_steps = 250", "num_steps = 200")).expect("write");
    let before = std::fs::read(&ckpt).expect("checkpoint");
    let out = run(&[
        "learner",
        "--listen",
        "127.0.0.1:0",
        "--config",
        s(&dir.join("other.toml")),
        "--out",
        s(&dir.join("run")),
        "--resume-if-any",
    ]);
    assert!(!out.status.success(), "a learner resumed a run with another configuration");
    assert!(stderr(&out).contains("another configuration"), "{}", stderr(&out));
    assert_eq!(std::fs::read(&ckpt).expect("checkpoint"), before);
}

#[test]
fn deploy_files_agree_with_the_binary() {
    let python = std::env::var_os("EEAC_PYTHON").unwrap_or_else(|| "python3".into());
    let has_yaml = std::process::Command::new(&python).args(["-c", "import yaml"]).status().is_ok_and(|s| s.success());
    if !has_yaml {
        assert!(std::env::var_os("CI").is_none(), "CI must provide PyYAML in EEAC_PYTHON (see .ci/run)");
        eprintln!("no Python with PyYAML: skipping the deploy/ checks");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/validate.py");
    let mut cmd = std::process::Command::new(&python);
    cmd.arg(script).args(["--eeac", env!("CARGO_BIN_EXE_eeac")]);
    // Schema validation where kubernetes-validate is installed beside that
    // Python (.ci/run installs it), and always in CI.
    let validator = Path::new(&python).parent().map(|d| d.join("kubernetes-validate"));
    if std::env::var_os("CI").is_some() || validator.is_some_and(|v| v.exists()) {
        cmd.arg("--strict");
    }
    let out = cmd.output().expect("python runs");
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
}

/// `GET path` over plain HTTP/1.1 from `addr`: (status line, body).
fn http_get(addr: &str, path: &str) -> (String, String) {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).expect("connect to the metrics port");
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").expect("send");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read");
    let (head, body) = response.split_once("\r\n\r\n").expect("a header and a body");
    (head.lines().next().unwrap_or_default().to_owned(), body.to_owned())
}

/// The value of the sample line `name` (with its labels) in `text`.
fn sample(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')).and_then(|v| v.parse().ok()))
}

#[test]
fn metrics_of_a_short_run_are_scraped_and_move() {
    let dir = scratch("metrics");
    let metrics = format!("127.0.0.1:{}", free_port());
    // Long enough that it is still training when scraped; stopped below.
    let (mut learner, url) = start_learner(&dir, 100_000_000, &["--metrics-listen", &metrics]);
    let (status, before) = http_get(&metrics, "/metrics");
    assert!(status.contains("200"), "{status}");
    assert_eq!(sample(&before, "eeac_env_steps_total"), Some(0.0), "{before}");
    assert_eq!(sample(&before, "eeac_updates_total"), Some(0.0), "{before}");
    assert_eq!(sample(&before, "eeac_update_duration_seconds_count"), Some(0.0), "{before}");
    assert_eq!(sample(&before, "eeac_phase{phase=\"waiting_for_actors\"}"), Some(1.0), "{before}");
    assert!(!before.contains("eeac_checkpoint_age_seconds"), "{before}");
    let (status, _) = http_get(&metrics, "/other");
    assert!(status.contains("404"), "{status}");

    let _a0 = crate::grpc::start_actor_over(&url, 0, "grpc");
    let _a1 = crate::grpc::start_actor_over(&url, 1, "grpc");
    wait_for("two updates in the metrics", || {
        sample(&http_get(&metrics, "/metrics").1, "eeac_updates_total").unwrap_or(0.0) >= 2.0
    });
    let (_, during) = http_get(&metrics, "/metrics");
    assert!(sample(&during, "eeac_env_steps_total").unwrap_or(0.0) >= 2000.0, "{during}");
    assert!(sample(&during, "eeac_collected_steps_total").unwrap_or(0.0) >= 2000.0, "{during}");
    assert!(sample(&during, "eeac_policy_version").unwrap_or(0.0) >= 2.0, "{during}");
    assert!(sample(&during, "eeac_update_duration_seconds_count").unwrap_or(0.0) >= 2.0, "{during}");
    assert!(sample(&during, "eeac_update_duration_seconds_sum").unwrap_or(0.0) > 0.0, "{during}");
    assert_eq!(sample(&during, "eeac_registered_actors"), Some(2.0), "{during}");
    assert!(sample(&during, "eeac_steps_per_second").unwrap_or(0.0) > 0.0, "{during}");
    // Checkpoints every 2000 steps: one exists and is young.
    let age = sample(&during, "eeac_checkpoint_age_seconds").expect("a checkpoint age");
    assert!((0.0..60.0).contains(&age), "{during}");
    crate::grpc::interrupt(&learner.0);
    assert!(exits_within(&mut learner, 60), "the learner failed");
}

/// Why `deploy/local-cluster.sh` cannot run here, if it cannot.
fn netns_unavailable() -> Option<String> {
    let uid = std::process::Command::new("id").arg("-u").output().map(|o| stdout(&o).trim().to_owned());
    if uid.as_deref().ok() != Some("0") {
        return Some("it needs root (network namespaces)".into());
    }
    for tool in ["openssl", "python3"] {
        if std::process::Command::new(tool).arg("--version").output().is_err() {
            return Some(format!("{tool} is not installed"));
        }
    }
    let probe = format!("eeac-probe-{}", std::process::id());
    match std::process::Command::new("ip").args(["netns", "add", &probe]).output() {
        Ok(o) if o.status.success() => {
            let _ = std::process::Command::new("ip").args(["netns", "del", &probe]).status();
            None
        }
        Ok(o) => Some(format!("`ip netns add` fails: {}", stderr(&o).trim())),
        Err(e) => Some(format!("no ip(8): {e}")),
    }
}

#[test]
fn namespace_rehearsal_trains_across_hosts_with_a_cut_link() {
    if let Some(why) = netns_unavailable() {
        eprintln!("skipped the namespace rehearsal (deploy/local-cluster.sh): {why}");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/local-cluster.sh");
    let out = std::process::Command::new(script).arg(env!("CARGO_BIN_EXE_eeac")).output().expect("script runs");
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    assert!(stdout(&out).contains("local cluster rehearsal passed"), "{}", stdout(&out));
    // Every namespace it made is gone.
    let left = std::process::Command::new("ip").args(["netns", "list"]).output().expect("ip runs");
    assert!(!stdout(&left).contains("-learner"), "namespaces left behind: {}", stdout(&left));
}

#[test]
fn a_local_grpc_training_ignores_exported_tls_settings() {
    // `eeac train --transport grpc` runs its processes over loopback
    // plaintext; TLS variables exported for other commands must not reach
    // them (the learner would serve TLS to actors dialling http://).
    let dir = scratch("tls-env");
    let junk = dir.join("junk.pem");
    std::fs::write(&junk, "not a certificate").expect("write");
    std::fs::write(dir.join("small.toml"), SMALL).expect("write config");
    let out = eeac()
        .args(["train", "--transport", "grpc", "--quiet", "--steps", "2000", "--config"])
        .arg(dir.join("small.toml"))
        .arg("--out")
        .arg(dir.join("run"))
        .env("EEAC_TLS_CERT", &junk)
        .env("EEAC_TLS_KEY", &junk)
        .env("EEAC_TLS_CA", &junk)
        .output()
        .expect("eeac runs");
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir.join("run/checkpoints/step-000002000.safetensors").exists());
}
