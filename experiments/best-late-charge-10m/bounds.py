"""Where the commanded duties sit, for checkpoints of best-late-charge-10m and
of best's own 10 M-step runs: the share of commanded duties at a bound of
[0, 1], the mean rotor travel per step, and the MAE, over the first `ep`
episode of each of the evaluation seeds 11-16 (used by no choice), actuator
noise off, with `eeac eval --trace`.

    python3 experiments/best-late-charge-10m/bounds.py EEAC RUNS...

Each RUN is a training run folder; its checkpoint at 7 M steps (before the
late charges start) and its final one are both read. Prints a Markdown
table: one row per run and checkpoint, the mean over the six seeds
(bounds.md is its output). best's own runs, `best-10m/s1` to `s3`, are
`eeac train --preset best --steps 10000000 --seed N --transport inproc`;
the others are the sweep's run folders.
"""
import csv
import os
import subprocess
import sys
import tempfile

SEEDS = range(11, 17)
RAD_S_TO_RPM = 60 / (2 * 3.141592653589793)


def trace(eeac, ckpt, seed, path):
    subprocess.run(
        [eeac, "eval", "--controller", ckpt, "--suite", "ep", "--episodes", "1", "--seed", str(seed),
         "--actuator-noise", "off", "--trace", path],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    at_bound, travel, err = 0, 0.0, 0.0
    prev = [0.0] * 4
    for r in rows:
        duties = [float(r[f"action{i}"]) for i in range(1, 5)]
        at_bound += sum(d <= 0.0 or d >= 1.0 for d in duties)
        rotor = [float(r[f"rotor{i}_rad_s"]) for i in range(1, 5)]
        travel += sum(abs(a - b) for a, b in zip(rotor, prev)) / 4 * RAD_S_TO_RPM
        prev = rotor
        err += sum(abs(float(r[f"target_{a}_rad_s"]) - float(r[f"omega_{a}_rad_s"])) for a in ("roll", "pitch", "yaw")) / 3
    n = len(rows)
    return at_bound / (4 * n), travel / n, err / n


def main():
    eeac, runs = sys.argv[1], sys.argv[2:]
    print("| run | checkpoint | duties at a bound | motor change (RPM/step) | MAE (rad/s) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for run in runs:
            ckpts = sorted(os.listdir(os.path.join(run, "checkpoints")))
            ckpts = [c for c in ckpts if c.endswith(".safetensors")]
            for name in ("step-007000000.safetensors", ckpts[-1]):
                stats = [trace(eeac, os.path.join(run, "checkpoints", name), s, os.path.join(tmp, "t.csv")) for s in SEEDS]
                mean = [sum(x[k] for x in stats) / len(stats) for k in range(3)]
                step = int(name[5:14])
                print(f"| {run} | {step / 1e6:g} M | {mean[0]:.0%} | {mean[1]:.1f} | {mean[2]:.3f} |")


if __name__ == "__main__":
    main()
