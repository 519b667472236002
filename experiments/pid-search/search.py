#!/usr/bin/env python3
"""A PID for the goal's corner: a direct search over the PID's gains, base
duty, integral limit and per-axis command limit (`command_limit`,
Betaflight's `pidsum_limit`) for the lowest tracking error under caps on
energy and motor change.

    EEAC=target/release/eeac experiments/pid-search/search.py --out efficient.toml

Objective, on the episodes of seed 11 (16 `ep`, 6 `step`, 4 `hold`,
actuator noise off; `--seed` and `--episodes` change them, and `--start`
starts from a PID file's `[pid]` table instead of the `iris` gains; none of the sweeps' 1 000 003, the checkpoint
selection's 2 000 003 or the held-out 5 000 011): the largest of the three
suites' MAE ratios to the `iris` PID at base duty 0.5 on the same
episodes, plus 5 x every excess of a suite's energy ratio over --energy-cap
or of its motor-change ratio over --motor-cap. The caps sit below the
goal's 0.7 and 1 to leave a margin for other episodes.

Search: a (1+1) evolution strategy in stages, from the `iris` gains at
base duty 0.25 with no command limit. A stage `TRIALS:STEP:SEED` runs
TRIALS trials from its own generator seeded SEED: each perturbs one to
three parameters (gains, integral limit and command limits by a factor
exp(N(0, STEP²)), the base duty by N(0, 0.05²)) and is kept when it
lowers the objective. The stage `limit` adds a command limit of 1 on
every axis (roll and pitch share one), which changes little until a later
stage lowers it (a command beyond 1 is one the mixer scales down anyway,
though cutting roll and pitch both can change their ratio), so the
objective is evaluated again there; a point that has a limit already skips
it. The same stages give the same search.
Progress goes to stderr; the result is written as a `[pid]` table.
"""
import argparse, atexit, json, math, os, random, shutil, subprocess, sys, tempfile, tomllib

ap = argparse.ArgumentParser()
ap.add_argument("--out", required=True)
ap.add_argument("--stages", default="500:0.3:1,1500:0.4:4,limit,1500:0.25:6,3000:0.35:8")
ap.add_argument("--energy-cap", type=float, default=0.68)
ap.add_argument("--motor-cap", type=float, default=0.97)
ap.add_argument("--seed", type=int, default=11, help="the episodes' seed")
ap.add_argument("--episodes", default="ep=16,step=6,hold=4", help="episodes per suite")
ap.add_argument("--start", help="a TOML file whose [pid] table is the first point (default: the iris gains at base duty 0.25)")
args = ap.parse_args()
EEAC = os.environ.get("EEAC", "eeac")
EPISODES_SEED = args.seed
SUITES = [(s, int(n)) for s, n in (item.split("=") for item in args.episodes.split(","))]
IRIS = dict(rp=15.1875, ri=384.433594, rd=0.648732, pp=15.0, pi=384.433594, pd=0.648732,
            yp=45.5625, yi=50.0, yd=0.34599, thr=0.5, il=0.3)
work = tempfile.mkdtemp()
atexit.register(shutil.rmtree, work, ignore_errors=True)


def table(p, name="searched"):
    limit = f"command_limit = [{p['lr']!r}, {p['lr']!r}, {p['ly']!r}]\n" if "lr" in p else ""
    return (f"[pid]\nname = \"{name}\"\nroll = [{p['rp']:.6f}, {p['ri']:.6f}, {p['rd']:.6f}]\n"
            f"pitch = [{p['pp']:.6f}, {p['pi']:.6f}, {p['pd']:.6f}]\nyaw = [{p['yp']:.6f}, {p['yi']:.6f}, {p['yd']:.6f}]\n"
            f"output_scale = 0.001\nthrottle = {p['thr']:.6f}\nintegral_limit = {p['il']:.6f}\n{limit}")


def metrics(p, suite, n):
    path = os.path.join(work, "pid.toml")
    with open(path, "w") as f:
        f.write(table(p))
    done = subprocess.run([EEAC, "eval", "--controller", "pid", "--config", path, "--suite", suite,
                           "--episodes", str(n), "--seed", str(EPISODES_SEED), "--actuator-noise", "off", "--json"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"eeac eval failed on\n{table(p)}\n{done.stderr}")
    m = json.loads(done.stdout)["summary"]
    return m["mae_rad_s"], m["energy_mech_j"], m["mean_motor_delta_rpm"]


reference = {s: metrics(IRIS, s, n) for s, n in SUITES}


def objective(p):
    ratios = {}
    for s, n in SUITES:
        m = metrics(p, s, n)
        ratios[s] = [m[k] / reference[s][k] for k in range(3)]
    excess = sum(max(0.0, r[1] - args.energy_cap) + max(0.0, r[2] - args.motor_cap) for r in ratios.values())
    return max(r[0] for r in ratios.values()) + 5.0 * excess, ratios


def start(path):
    with open(path, "rb") as f:
        pid = tomllib.load(f)["pid"]
    p = dict(rp=pid["roll"][0], ri=pid["roll"][1], rd=pid["roll"][2], pp=pid["pitch"][0], pi=pid["pitch"][1],
             pd=pid["pitch"][2], yp=pid["yaw"][0], yi=pid["yaw"][1], yd=pid["yaw"][2], thr=pid["throttle"],
             il=pid["integral_limit"])
    if "command_limit" in pid:
        p.update(lr=pid["command_limit"][0], ly=pid["command_limit"][2])
    return p


point = start(args.start) if args.start else dict(IRIS, thr=0.25)
value, ratios = objective(point)
print(f"start: objective {value:.4f}", file=sys.stderr, flush=True)
for stage in args.stages.split(","):
    if stage == "limit":
        if "lr" in point:
            continue
        point = dict(point, lr=1.0, ly=1.0)
        value, ratios = objective(point)
        continue
    trials, step, seed = stage.split(":")
    rng, step = random.Random(int(seed)), float(step)
    keys = list(point)
    for t in range(int(trials)):
        trial = dict(point)
        for k in rng.sample(keys, rng.choice([1, 2, 3])):
            if k == "thr":
                trial[k] = min(0.6, max(0.05, trial[k] + rng.gauss(0.0, 0.05)))
            elif k in ("lr", "ly"):
                trial[k] = min(1.0, max(0.01, trial[k] * math.exp(rng.gauss(0.0, step))))
            else:
                trial[k] *= math.exp(rng.gauss(0.0, step))
        v, r = objective(trial)
        if v < value:
            point, value, ratios = trial, v, r
            shown = ", ".join(f"{s} {a:.3f}/{b:.3f}/{c:.3f}" for s, (a, b, c) in r.items())
            print(f"stage {stage} trial {t}: objective {v:.4f} (MAE/energy/motor change: {shown})",
                  file=sys.stderr, flush=True)
with open(args.out, "w") as f:
    f.write(f"# experiments/pid-search/search.py --stages {args.stages} --energy-cap {args.energy_cap} "
            f"--motor-cap {args.motor_cap} --seed {args.seed} --episodes {args.episodes}"
            + (f" --start {args.start}" if args.start else "") + "\n")
    f.write(f"# On its search episodes (seed {args.seed}), MAE / energy / motor change against the `iris` PID:\n")
    for s, (a, b, c) in ratios.items():
        f.write(f"#   {s}: {a:.3f} / {b:.3f} / {c:.3f}\n")
    f.write(table(point, "efficient"))
