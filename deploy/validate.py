#!/usr/bin/env python3
"""Checks deploy/ against itself and against the eeac binary, offline.

    python3 deploy/validate.py --eeac target/debug/eeac [--strict]

* Every YAML document of compose.yaml, compose.tls.yaml and the Kubernetes
  manifests parses; compose.tls.yaml's commands are compose.yaml's with
  the TLS flags added, from its mounted directory.
* Each kustomization names files that exist; `kubectl kustomize` builds it
  when kubectl is installed (else the listed resources are read as they are).
* With --strict, kubernetes-validate (PyPI) checks every built document
  against the Kubernetes schemas in strict mode (unknown fields refused).
* Kinds: the learner, the actors and the sweep are Jobs (a finished run
  ends), the actors and the sweep indexed; restart policies restart failures.
* Labels and selectors: the Service selects the learner's pods and no other.
* Ports and probes: the gRPC port is `eeac learner --help`'s default port of
  --listen; probes are native gRPC probes on the --health-listen port and ask
  for a service the learner's health service reports; the metrics port
  agrees between --metrics-listen, the container port, the Service, the
  Prometheus annotations, Compose and the Dockerfile's EXPOSE.
* Flags: every flag given to an eeac subcommand is listed by that
  subcommand's --help; the binary is `eeac` (directly, through
  deploy/eeac-restartable, or `exec eeac` in a shell).
* The sweep Job's shell arithmetic maps its indices onto every point x seed
  of its grid exactly once.

Exits non-zero with every problem listed.
"""

import argparse
import itertools
import os
import re
import shutil
import subprocess
import sys
import tomllib

import yaml

DEPLOY = os.path.dirname(os.path.abspath(__file__))
PROBLEMS = []
# The services the learner's health service reports: the server as a whole
# ("") and the Learner service (learner/src/service.rs).
HEALTH_SERVICES = {"", "eeac.v1.Learner"}


def problem(message):
    PROBLEMS.append(message)


def load_all(path):
    with open(path, encoding="utf-8") as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


class Binary:
    """The eeac binary's --help, per subcommand."""

    def __init__(self, path):
        self.path = path
        self.cache = {}

    def help(self, sub):
        if sub not in self.cache:
            out = subprocess.run([self.path, *sub.split(), "--help"], capture_output=True, text=True, check=False)
            if out.returncode != 0:
                problem(f"`eeac {sub} --help` failed: {out.stderr.strip()}")
            self.cache[sub] = out.stdout
        return self.cache[sub]

    def flags(self, sub):
        return set(re.findall(r"--[a-z][a-z0-9-]*", self.help(sub)))

    def default(self, sub, flag):
        """The `[default: ...]` of `flag` in `eeac sub --help`."""
        text = self.help(sub)
        at = text.find(f"{flag} ")
        if at < 0:
            return None
        m = re.search(r"\[default: ([^\]]+)\]", text[at:])
        return m.group(1) if m else None


def eeac_args(command, args, where):
    """The eeac argument list a container runs, or None if it runs no eeac."""
    command = list(command or [])
    args = list(args or [])
    if command in ([], ["eeac"], ["eeac-restartable"]):
        return args
    if command[:2] == ["/bin/sh", "-c"] and args:
        script = " ".join(args)
        m = re.search(r"exec eeac (.*)", script, re.S)
        if not m:
            problem(f"{where}: a shell command that does not `exec eeac`")
            return None
        # The shell words, with quoted arithmetic kept as one word.
        return re.findall(r'"[^"]*"|\S+', m.group(1))
    problem(f"{where}: runs {command}, not eeac")
    return None


def flag_values(args):
    """`--flag=value` and `--flag value` pairs, and the subcommand."""
    values = {}
    i = 0
    while i < len(args):
        a = args[i]
        if a.startswith("--"):
            if "=" in a:
                k, v = a.split("=", 1)
                values[k] = v
            elif i + 1 < len(args) and not args[i + 1].startswith("--"):
                values[a] = args[i + 1]
                i += 1
            else:
                values[a] = True
        i += 1
    return values


def check_flags(binary, args, where):
    if not args:
        problem(f"{where}: no eeac subcommand")
        return None, {}
    sub = args[0]
    if sub == "checkpoints":
        sub = " ".join(args[:2])
    known = binary.flags(sub)
    values = flag_values(args[len(sub.split()):])
    for flag in values:
        if flag not in known:
            problem(f"{where}: `eeac {sub}` has no flag {flag}")
    return sub, values


def port_of(addr):
    return int(str(addr).rsplit(":", 1)[1])


def check_dockerfile(ports):
    path = os.path.join(DEPLOY, "Dockerfile")
    text = open(path, encoding="utf-8").read()
    if 'ENTRYPOINT ["eeac"]' not in text:
        problem("Dockerfile: the entry point is not eeac")
    users = re.findall(r"^USER (\S+)", text, re.M)
    if not users or users[-1].split(":")[0] in ("0", "root"):
        problem("Dockerfile: the runtime stage does not run as a non-root user")
    if "COPY deploy/eeac-restartable /usr/local/bin/eeac-restartable" not in text:
        problem("Dockerfile: eeac-restartable is not installed")
    exposed = {int(p) for line in re.findall(r"^EXPOSE (.*)$", text, re.M) for p in line.split()}
    for name, port in ports.items():
        if port not in exposed:
            problem(f"Dockerfile: the {name} port {port} is not EXPOSEd ({sorted(exposed)})")
    if "cargo build --release --locked --bin eeac" not in text:
        problem("Dockerfile: no `cargo build --release --locked --bin eeac`")


def shell_default(value):
    """A Compose value with every `${VAR:-default}` replaced by its default."""
    return re.sub(r"\$\{[A-Z_][A-Z0-9_]*:-([^}]*)\}", r"\1", str(value))


def check_compose(binary, ports):
    path = os.path.join(DEPLOY, "compose.yaml")
    docs = load_all(path)
    if len(docs) != 1:
        problem(f"compose.yaml: {len(docs)} documents, expected 1")
        return
    services = docs[0].get("services", {})
    for name in ("learner", "actor"):
        if name not in services:
            problem(f"compose.yaml: no service {name}")
            return
    learner, actor = services["learner"], services["actor"]
    for name, svc in services.items():
        build = svc.get("build")
        if not build:
            problem(f"compose.yaml: {name} has no build section (`up --build` would pull its image)")
        elif not os.path.exists(os.path.join(DEPLOY, build["context"], build["dockerfile"])):
            problem(f"compose.yaml: {name} builds from a Dockerfile that does not exist")
        command = svc.get("command", [])
        if svc.get("entrypoint") != [] or not command or command[0] != "eeac-restartable":
            problem(f"compose.yaml: {name} does not run eeac-restartable as its command")
            continue
        if not os.path.exists(os.path.join(DEPLOY, shell_default(svc.get("env_file", ["?"])[0]) + ".example")):
            problem(f"compose.yaml: {name}'s env_file has no .example beside it")
    _, lv = check_flags(binary, learner["command"][1:], "compose learner")
    _, av = check_flags(binary, actor["command"][1:], "compose actor")
    if port_of(lv.get("--listen", ":0")) != ports["grpc"]:
        problem("compose.yaml: the learner does not listen on the gRPC port")
    if port_of(lv.get("--metrics-listen", ":0")) != ports["metrics"]:
        problem("compose.yaml: the learner's metrics port is not the metrics port")
    if av.get("--learner") != f"http://learner:{ports['grpc']}":
        problem(f"compose.yaml: the actor dials {av.get('--learner')}")
    health_port = port_of(lv.get("--health-listen", ":0"))
    test = learner.get("healthcheck", {}).get("test", [])
    if test[:3] != ["CMD", "eeac", "health"]:
        problem("compose.yaml: the learner's health check is not `eeac health`")
    else:
        _, hv = check_flags(binary, test[2:], "compose health check")
        if port_of(hv.get("--learner", ":0")) != health_port:
            problem("compose.yaml: the health check does not ask the --health-listen port")
        if hv.get("--service", "") not in HEALTH_SERVICES:
            problem("compose.yaml: the health check asks for a service the learner does not report")
    published = {port_of(p.rsplit(":", 1)[0] + ":" + p.rsplit(":", 1)[1]) for p in learner.get("ports", [])}
    for name in ("grpc", "metrics"):
        if ports[name] not in published:
            problem(f"compose.yaml: the learner does not publish the {name} port")
    mounts = learner.get("volumes", [])
    if not any(m.startswith("runs:/runs") for m in mounts) or "runs" not in docs[0].get("volumes", {}):
        problem("compose.yaml: the run directory is not on the named volume `runs`")
    if not str(lv.get("--out", "")).startswith("/runs/"):
        problem("compose.yaml: --out is not on the runs volume")
    for m in mounts:
        src = shell_default(m).split(":")[0]
        if src.startswith(".") and not os.path.exists(os.path.join(DEPLOY, src)):
            problem(f"compose.yaml: mounts {src}, which does not exist")
    if actor.get("depends_on", {}).get("learner", {}).get("condition") != "service_healthy":
        problem("compose.yaml: the actors do not wait for a healthy learner")
    for name, svc in services.items():
        if svc.get("read_only") is not True or svc.get("cap_drop") != ["ALL"]:
            problem(f"compose.yaml: {name} does not run with a read-only root and every capability dropped")
        if "no-new-privileges:true" not in svc.get("security_opt", []):
            problem(f"compose.yaml: {name} allows privilege escalation")
    check_compose_tls(binary, ports, learner, actor)


def check_compose_tls(binary, ports, learner, actor):
    """compose.tls.yaml: compose.yaml's commands with the TLS flags added,
    the files from the mounted directory, the actors dialling https."""
    path = os.path.join(DEPLOY, "compose.tls.yaml")
    services = load_all(path)[0].get("services", {})
    tls_flags = ("--tls-cert", "--tls-key", "--tls-ca")
    for name, base in (("learner", learner), ("actor", actor)):
        svc = services.get(name)
        if not svc:
            problem(f"compose.tls.yaml: no service {name}")
            continue
        command = svc.get("command", [])
        _, values = check_flags(binary, command[1:], f"compose.tls {name}")
        mounts = [shell_default(m).split(":") for m in svc.get("volumes", [])]
        for flag in tls_flags:
            if not any(str(values.get(flag, "")).startswith(m[1] + "/") for m in mounts if len(m) > 1):
                problem(f"compose.tls.yaml: {name}'s {flag} is not in a mounted directory")
        # Everything but the TLS flags (and the scheme) as in compose.yaml.
        rest = [a for a in command if a.split("=")[0] not in tls_flags]
        expected = [a.replace("--learner=http://", "--learner=https://") for a in base["command"]]
        if rest != expected:
            problem(f"compose.tls.yaml: {name}'s command is not compose.yaml's with the TLS flags added")


def kustomize(directory):
    """The built documents of a kustomization, and its own problems."""
    path = os.path.join(directory, "kustomization.yaml")
    k = load_all(path)[0]
    rel = os.path.relpath(directory, DEPLOY)
    for f in k.get("resources", []):
        if not os.path.exists(os.path.join(directory, f)):
            problem(f"{rel}/kustomization.yaml: resource {f} does not exist")
    for g in k.get("configMapGenerator", []) + k.get("secretGenerator", []):
        for f in g.get("files", []):
            if not os.path.exists(os.path.join(directory, f.split("=")[-1])):
                problem(f"{rel}/kustomization.yaml: generator file {f} does not exist")
    kubectl = shutil.which("kubectl")
    if kubectl:
        out = subprocess.run([kubectl, "kustomize", directory], capture_output=True, text=True, check=False)
        if out.returncode != 0:
            problem(f"kubectl kustomize {rel}: {out.stderr.strip()}")
            return [], k
        return [d for d in yaml.safe_load_all(out.stdout) if d], k
    print(f"kubectl not found: reading {rel}'s resources unbuilt", file=sys.stderr)
    docs = []
    for f in k.get("resources", []):
        docs += load_all(os.path.join(directory, f))
    return docs, k


def find(docs, kind, name):
    for d in docs:
        if d.get("kind") == kind and d.get("metadata", {}).get("name") == name:
            return d
    problem(f"no {kind} {name}")
    return None


def container(job, name):
    for c in job["spec"]["template"]["spec"]["containers"]:
        if c["name"] == name:
            return c
    problem(f"{job['metadata']['name']}: no container {name}")
    return {}


def resolve(value, env):
    """Expands Kubernetes' $(VAR) from literal env values."""
    return re.sub(r"\$\((\w+)\)", lambda m: str(env.get(m.group(1), m.group(0))), str(value))


def check_job_common(job, where):
    spec = job["spec"]
    pod = spec["template"]["spec"]
    if pod.get("restartPolicy") not in ("OnFailure", "Never"):
        problem(f"{where}: restartPolicy must be OnFailure or Never")
    if not pod.get("securityContext", {}).get("runAsNonRoot"):
        problem(f"{where}: does not require a non-root user")
    labels = spec["template"]["metadata"].get("labels", {})
    for key in ("app.kubernetes.io/name", "app.kubernetes.io/component"):
        if key not in labels:
            problem(f"{where}: pod template has no label {key}")
    for c in pod["containers"]:
        res = c.get("resources", {})
        if not res.get("requests") or not res.get("limits"):
            problem(f"{where}/{c['name']}: no resource requests and limits")
    return labels


def check_k8s(binary, ports, strict):
    docs, _ = kustomize(os.path.join(DEPLOY, "k8s"))
    sweep_docs, _ = kustomize(os.path.join(DEPLOY, "k8s", "sweep"))
    collect = load_all(os.path.join(DEPLOY, "k8s", "sweep", "collect.yaml"))
    inspect = load_all(os.path.join(DEPLOY, "k8s", "inspect.yaml"))
    everything = docs + sweep_docs + collect + inspect
    claims = {d["metadata"]["name"] for d in docs if d.get("kind") == "PersistentVolumeClaim"}
    for v in inspect[0]["spec"]["volumes"] if inspect else []:
        if v.get("persistentVolumeClaim", {}).get("claimName") not in claims:
            problem("inspect.yaml: does not mount the run volume's claim")
    for d in everything:
        for key in ("apiVersion", "kind", "metadata"):
            if key not in d:
                problem(f"a document without {key}: {str(d)[:80]}")
    if strict:
        validate_schemas(everything)

    learner = find(docs, "Job", "eeac-learner")
    actors = find(docs, "Job", "eeac-actors")
    service = find(docs, "Service", "eeac-learner")
    if not (learner and actors and service):
        return
    learner_labels = check_job_common(learner, "learner Job")
    actor_labels = check_job_common(actors, "actors Job")
    lc = container(learner, "learner")
    ac = container(actors, "actor")
    lenv = {e["name"]: e.get("value") for e in lc.get("env", [])}
    largs = [resolve(a, lenv) for a in eeac_args(lc.get("command"), lc.get("args"), "learner") or []]
    _, lv = check_flags(binary, largs, "learner Job")
    aargs = eeac_args(ac.get("command"), ac.get("args"), "actor") or []
    _, av = check_flags(binary, aargs, "actors Job")

    # The actor count is one number.
    spec = actors["spec"]
    if spec.get("completionMode") != "Indexed":
        problem("actors Job: not an indexed Job (stable ids need the index)")
    if spec.get("completions") != spec.get("parallelism"):
        problem("actors Job: parallelism differs from completions (every actor runs at once)")
    if str(lv.get("--actors")) != str(spec.get("completions")):
        problem(f"learner --actors {lv.get('--actors')} but {spec.get('completions')} actors")
    if av.get("--id") != "$(JOB_COMPLETION_INDEX)":
        problem("actors Job: --id is not the completion index")
    if "--resume-if-any" not in lv:
        problem("learner Job: a restarted learner would not resume (--resume-if-any)")

    # Ports, probes and the Service.
    cports = {p["name"]: p["containerPort"] for p in lc.get("ports", [])}
    if port_of(lv.get("--listen", ":0")) != ports["grpc"] or cports.get("grpc") != ports["grpc"]:
        problem("learner Job: the gRPC port is not eeac's default port")
    if port_of(lv.get("--metrics-listen", ":0")) != ports["metrics"] or cports.get("metrics") != ports["metrics"]:
        problem("learner Job: the metrics port disagrees")
    annotations = learner["spec"]["template"]["metadata"].get("annotations", {})
    if annotations.get("prometheus.io/port") != str(ports["metrics"]):
        problem("learner Job: the Prometheus annotation names another port")
    health_port = port_of(lv.get("--health-listen", ":0"))
    if cports.get("health") != health_port:
        problem("learner Job: the health port is not a container port")
    for kind in ("readinessProbe", "livenessProbe"):
        probe = lc.get(kind, {}).get("grpc")
        if probe is None:
            problem(f"learner Job: {kind} is not a native gRPC probe")
        elif probe.get("port") != health_port:
            problem(f"learner Job: {kind} asks port {probe.get('port')}, not --health-listen's {health_port}")
        elif probe.get("service", "") not in HEALTH_SERVICES:
            problem(f"learner Job: {kind} asks for service {probe.get('service')!r}, not reported")
    selector = service["spec"].get("selector", {})
    if not selector or any(learner_labels.get(k) != v for k, v in selector.items()):
        problem("Service: its selector does not select the learner's pods")
    if all(actor_labels.get(k) == v for k, v in selector.items()):
        problem("Service: its selector also selects the actors")
    for p in service["spec"]["ports"]:
        if p["targetPort"] not in cports:
            problem(f"Service: targetPort {p['targetPort']} is not a learner container port")
        elif cports[p["targetPort"]] != p["port"]:
            problem(f"Service: port {p['port']} maps to container port {cports[p['targetPort']]}")
    host = f"{service['metadata']['name']}:{ports['grpc']}"
    if av.get("--learner") != f"https://{host}":
        problem(f"actors Job: dials {av.get('--learner')}, not https://{host}")

    # Volumes: the run directory on the claim; TLS files from Secrets.
    pod = learner["spec"]["template"]["spec"]
    claims = {v["name"]: v["persistentVolumeClaim"]["claimName"] for v in pod["volumes"] if "persistentVolumeClaim" in v}
    mounts = {m["mountPath"]: m["name"] for m in lc.get("volumeMounts", [])}
    runs = [path for path, name in mounts.items() if name in claims and str(lv.get("--out", "")).startswith(path)]
    if not runs:
        problem("learner Job: --out is not on a persistent volume")
    elif not find(docs, "PersistentVolumeClaim", claims[mounts[runs[0]]]):
        pass
    for c, values, job in ((lc, lv, learner), (ac, av, actors)):
        vols = {v["name"]: v for v in job["spec"]["template"]["spec"]["volumes"]}
        cm = {m["mountPath"]: m["name"] for m in c.get("volumeMounts", [])}
        for flag in ("--tls-cert", "--tls-key", "--tls-ca"):
            path = values.get(flag)
            if not path:
                problem(f"{job['metadata']['name']}: no {flag}")
                continue
            mount = [m for m in cm if path.startswith(m + "/")]
            if not mount or "secret" not in vols.get(cm[mount[0]], {}):
                problem(f"{job['metadata']['name']}: {flag} {path} is not in a Secret volume")
        token = [e for e in c.get("env", []) if e["name"] == "EEAC_AUTH_TOKEN"]
        if not token or "secretKeyRef" not in token[0].get("valueFrom", {}):
            problem(f"{job['metadata']['name']}: the token is not from a Secret")
    config_mount = [m for m in mounts if str(lv.get("--config", "")).startswith(m + "/")]
    if not config_mount:
        problem("learner Job: --config is not on a mounted volume")

    check_evaluator(binary, docs, host)
    check_sweep(binary, sweep_docs, collect)


def check_evaluator(binary, docs, host):
    """The live evaluator: eeac eval --follow of this learner, its output
    on a claim of its own, TLS files and the token from Secrets."""
    job = find(docs, "Job", "eeac-evaluator")
    if not job:
        return
    check_job_common(job, "evaluator Job")
    c = container(job, "evaluator")
    args = eeac_args(c.get("command"), c.get("args"), "evaluator") or []
    _, v = check_flags(binary, args, "evaluator Job")
    if args[:1] != ["eval"] or "--follow" not in v:
        problem("evaluator Job: does not run eeac eval --follow")
    if v.get("--learner") != f"https://{host}":
        problem(f"evaluator Job: follows {v.get('--learner')}, not https://{host}")
    pod = job["spec"]["template"]["spec"]
    vols = {x["name"]: x for x in pod["volumes"]}
    mounts = {m["mountPath"]: m["name"] for m in c.get("volumeMounts", [])}
    out = [m for m in mounts if str(v.get("--out", "")).startswith(m + "/")]
    claim = vols.get(mounts[out[0]], {}).get("persistentVolumeClaim", {}).get("claimName") if out else None
    if not claim or not find(docs, "PersistentVolumeClaim", claim):
        problem("evaluator Job: --out is not on a persistent volume of the kustomization")
    for flag in ("--tls-cert", "--tls-key", "--tls-ca"):
        path = v.get(flag)
        mount = [m for m in mounts if path and path.startswith(m + "/")]
        if not mount or "secret" not in vols.get(mounts[mount[0]], {}):
            problem(f"evaluator Job: {flag} {path} is not in a Secret volume")
    token = [e for e in c.get("env", []) if e["name"] == "EEAC_AUTH_TOKEN"]
    if not token or "secretKeyRef" not in token[0].get("valueFrom", {}):
        problem("evaluator Job: the token is not from a Secret")


def check_sweep(binary, docs, collect):
    job = find(docs, "Job", "eeac-sweep")
    if not job:
        return
    check_job_common(job, "sweep Job")
    spec = job["spec"]
    if spec.get("completionMode") != "Indexed":
        problem("sweep Job: not an indexed Job")
    c = job["spec"]["template"]["spec"]["containers"][0]
    env = {e["name"]: e.get("value") for e in c.get("env", [])}
    words = eeac_args(c.get("command"), c.get("args"), "sweep Job") or []
    # Flag names, without evaluating the shell.
    check_flags(binary, [w.strip('"') for w in words], "sweep Job")
    seeds = int(env["SEEDS"])
    grid_path = os.path.join(DEPLOY, "k8s", "sweep", "grid.toml")
    with open(grid_path, "rb") as f:
        grid = tomllib.load(f)
    axes = grid.get("axes", {})
    points = len(grid.get("point", [])) + (
        len(list(itertools.product(*axes.values()))) if axes else (0 if grid.get("point") else 1)
    )
    if spec["completions"] != points * seeds:
        problem(f"sweep Job: {spec['completions']} completions for {points} points x {seeds} seeds")
    # Run the Job's shell line with a stand-in eeac that prints its
    # arguments, once per index.
    script = " ".join(c["args"])
    seen = []
    for index in range(spec["completions"]):
        out = subprocess.run(
            ["/bin/sh", "-c", "eeac() { printf '%s\\n' \"$@\"; }; " + script.replace("exec eeac", "eeac")],
            env={**os.environ, **env, "JOB_COMPLETION_INDEX": str(index)},
            capture_output=True,
            text=True,
            check=False,
        )
        got = flag_values(out.stdout.split("\n"))
        seen.append((int(got["--point"]), int(got["--seed"])))
    want = [(p, s) for p in range(points) for s in range(1, seeds + 1)]
    if sorted(seen) != want:
        problem(f"sweep Job: indices map to {sorted(seen)}, not every point x seed once")
    cj = collect[0] if collect else None
    if not cj or cj.get("kind") != "Job":
        problem("collect.yaml: not a Job")
        return
    cc = cj["spec"]["template"]["spec"]["containers"][0]
    _, cv = check_flags(binary, eeac_args(cc.get("command"), cc.get("args"), "collect") or [], "collect Job")
    sweep_out = re.search(r"--out (\S+)", script)
    if "--collect" not in cv or not sweep_out or cv.get("--out") != sweep_out.group(1):
        problem("collect.yaml: does not --collect the sweep's --out")


def validate_schemas(docs):
    """kubernetes-validate --strict over every document."""
    exe = shutil.which("kubernetes-validate") or os.path.join(os.path.dirname(sys.executable), "kubernetes-validate")
    if not os.path.exists(exe):
        problem("--strict: kubernetes-validate is not installed (pip install kubernetes-validate)")
        return
    tmp = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"eeac-manifests-{os.getpid()}.yaml")
    with open(tmp, "w", encoding="utf-8") as f:
        yaml.safe_dump_all(docs, f)
    out = subprocess.run([exe, "--strict", "--quiet", tmp], capture_output=True, text=True, check=False)
    os.remove(tmp)
    if out.returncode != 0:
        problem("kubernetes-validate --strict: " + (out.stdout + out.stderr).strip())


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--eeac", required=True, help="the eeac binary")
    parser.add_argument("--strict", action="store_true", help="also validate against the Kubernetes schemas")
    args = parser.parse_args()
    binary = Binary(args.eeac)
    listen = binary.default("learner", "--listen")
    if not listen:
        problem("`eeac learner --help` shows no default for --listen")
        listen = "127.0.0.1:50051"
    ports = {"grpc": port_of(listen), "health": 50052, "metrics": 9464}
    if "--metrics-listen" not in binary.flags("learner") or "--health-listen" not in binary.flags("learner"):
        problem("`eeac learner` has no --metrics-listen or --health-listen")
    check_dockerfile(ports)
    check_compose(binary, ports)
    check_k8s(binary, ports, args.strict)
    for p in PROBLEMS:
        print(f"problem: {p}", file=sys.stderr)
    if PROBLEMS:
        sys.exit(1)
    print("deploy/: compose.yaml, the Dockerfile and the Kubernetes manifests agree with eeac")


if __name__ == "__main__":
    main()
