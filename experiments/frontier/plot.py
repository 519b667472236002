#!/usr/bin/env python3
"""Draws every 10 M-step sweep point of experiments (3 training seeds; 5 in
intgamma-10m), the 100 M-step points and the shorter budgets of
best-gyro-budget and best-gyro-budget-power on one MAE-energy plane, next to
the PID and the PID moved to lower base duties, with its gains as shipped
and as tuned, and beside it the same points on the MAE-motor change
plane. The paper's method and gymfc-ppo are drawn beside the points that
leave it: a shaft-power charge in the reward, the widened sigmoid of a
diagnostic build (experiments/widehead-3m), and the policy as a correction
to a PID (`[residual]`).

    python3 experiments/frontier/plot.py            # needs matplotlib

Each point is the mean over its training seeds of the final checkpoint's
`ep` MAE and shaft energy (actuator noise off, the sweeps' 20 episodes of
seed 1 000 003), divided by the PID's on the same episodes; the bars are one
sample standard deviation. Writes frontier.png, frontier.svg and
frontier.csv beside this script, and corner.png and corner.svg: the goal's
corner of the motor-change panel, zoomed.
"""
import csv
import os
import statistics

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
SWEEPS = os.path.join(HERE, "..")

# (sweep directory, point name in its results.csv, label, family, annotate?)
PAPER_METHOD = "sigmoid head, OU noise, eeac reward (the paper's method)"
GYMFC = "linear head, no OU noise, gymfc reward (gymfc-ppo)"
POWER = "the paper's method + a shaft-power charge (reward.power_weight; not the paper's reward)"
GYMFC_POWER = "gymfc-ppo + integral 0.02 + a shaft-power charge"
WIDE = "sigmoid widened to (-0.25, 1.25), OU noise, eeac reward (a diagnostic build)"
BUDGET = "100 M steps, the learning rate annealed over all of them (the first best among them)"
RESIDUAL = "the policy as a correction to a PID at base duty 0.5 ([residual]), best's settings"
EFFICIENT = "the policy as a correction to the efficient PID (configs/pid-efficient.toml), best's settings"
NOISE = "the same with the OU noise in every training episode"
GYRO = "the same with the gyro's rate observed, lr 1e-4, std 0.05, c 3, on 10 M steps and fewer"
POINTS = [
    ("presets-10m", "paper", "paper", PAPER_METHOD, True),
    ("balanced-10m", "lr3e-4+std0.25+alpha3", "eeac", PAPER_METHOD, True),
    ("presets-10m", "lr3e-4+std0.5+alpha1", "std 0.5, α 1", PAPER_METHOD, False),
    ("presets-10m", "lr3e-4+std0.5+alpha3", "std 0.5, α 3", PAPER_METHOD, False),
    ("intsmall-10m", "eeac+int0.05", "+ integral 0.05", PAPER_METHOD, True),
    ("intsmall-10m", "eeac+int0.1", "+ integral 0.1", PAPER_METHOD, False),
    ("intband-10m", "int0.2+band1", "+ integral 0.2, band 1", PAPER_METHOD, False),
    ("integral-10m", "eeac+int2", "+ integral 2", PAPER_METHOD, False),
    ("integral-10m", "eeac+int2+prev+hist1", "+ integral 2, prev., 1 frame", PAPER_METHOD, False),
    ("final-10m", "eeac+prev+hist1", "+ prev., 1 frame", PAPER_METHOD, False),
    ("intmore-10m", "eeac+envs5", "+ 5 envs/actor", PAPER_METHOD, False),
    ("intmore-10m", "eeac+int0.05+envs5", "+ integral 0.05, 5 envs/actor", PAPER_METHOD, False),
    ("intmore-10m", "eeac+int0.05+mb8", "+ integral 0.05, minibatch 8", PAPER_METHOD, True),
    ("intepisode-10m", "eeac+int0.05+ep0.5s", "+ integral 0.05, 0.5 s episodes", PAPER_METHOD, False),
    ("intepisode-10m", "eeac+int0.05+ep0.75s", "+ integral 0.05, 0.75 s episodes", PAPER_METHOD, False),
    ("intepisode-10m", "eeac+int0.05+ep0.5s+mb8", "+ integral 0.05, 0.5 s episodes, minibatch 8", PAPER_METHOD, False),
    ("intgamma-10m", "+ep0.5s+gamma0.985", "eeac-integral", PAPER_METHOD, True),
    ("intgamma-10m", "+ep0.5s+gamma0.98", "+ integral 0.05, 0.5 s episodes, γ 0.98", PAPER_METHOD, False),
    ("intgamma-10m", "+ep0.5s+gamma0.985+duty0.3", "+ integral 0.05, duty 0.3, 0.5 s episodes, γ 0.985", PAPER_METHOD, False),
    ("intenergy-10m", "int0.05+duty0.3", "+ integral 0.05, duty 0.3", PAPER_METHOD, False),
    ("intenergy-10m", "int0.05+duty0.3+ep0.5s", "eeac-low-energy", PAPER_METHOD, True),
    ("intenergy-alpha-10m", "int0.05+duty0.3+ep0.5s+alpha4", "eeac-low-energy, α 4", PAPER_METHOD, False),
    ("intenergy-alpha-10m", "int0.05+duty0.3+ep0.5s+alpha5", "eeac-low-energy, α 5", PAPER_METHOD, False),
    ("intenergy-episode-10m", "int0.05+duty0.3+ep0.75s", "+ integral 0.05, duty 0.3, 0.75 s episodes", PAPER_METHOD, False),
    ("intenergy-more-10m", "int0.05+duty0.3+ep0.6s", "+ integral 0.05, duty 0.3, 0.6 s episodes", PAPER_METHOD, False),
    ("intenergy-more-10m", "int0.05+duty0.25+ep0.5s", "+ integral 0.05, duty 0.25, 0.5 s episodes", PAPER_METHOD, False),
    ("rate-10m", "eeac+rate", "+ measured rate", PAPER_METHOD, False),
    ("rate-10m", "eeac+int0.05+rate", "+ integral 0.05, measured rate", PAPER_METHOD, False),
    ("width64-10m/eeac", "eeac", "64-wide layers", PAPER_METHOD, False),
    ("width64-10m/eeac", "eeac+int0.05", "64-wide + integral 0.05", PAPER_METHOD, False),
    ("presets-10m", "gymfc-ppo+lr3e-4+std0.5", "gymfc-ppo", GYMFC, True),
    ("gymfc-int-10m", "gymfc-ppo", "gymfc-ppo (rerun)", GYMFC, False),
    ("gymfc-int-10m", "gymfc-ppo+int0.02", "gymfc-ppo + integral 0.02", GYMFC, True),
    ("gymfc-int-10m", "gymfc-ppo+int0.05", "gymfc-ppo + integral 0.05", GYMFC, False),
    ("final-10m", "gymfc-ppo+std1", "gymfc-ppo, std 1", GYMFC, False),
    ("width64-10m/gymfc-ppo", "gymfc-ppo", "gymfc-ppo, 64-wide", GYMFC, False),
    ("power-10m", "+power0.01", "eeac-integral + power 0.01", POWER, False),
    ("power-10m", "+power0.03", "eeac-power", POWER, True),
    ("gymfc-power-10m", "+power0.01", "gymfc-ppo + power 0.01", GYMFC_POWER, False),
    ("gymfc-power-10m", "+power0.03", "gymfc-ppo + power 0.03", GYMFC_POWER, True),
    ("widehead-10m", "eeac", "widened head", WIDE, False),
    ("widehead-10m", "eeac+duty0.3", "widened head, duty 0.3", WIDE, False),
    ("widehead-10m", "eeac-integral", "widened head, eeac-integral settings", WIDE, False),
    ("widehead-power-10m", "widened+power0.01", "widened head, eeac-integral settings, power 0.01", WIDE, False),
    ("widehead-power-10m", "widened+power0.03", "widened head, eeac-integral settings, power 0.03", WIDE, False),
    ("best-budget-100m", "lead", "power 0.03, 100 M", BUDGET, True),
    ("best-budget-100m", "eeac-power", "eeac-power, 100 M", BUDGET, True),
    ("best-power-100m", "base", "first best (power 0.05, 100 M)", BUDGET, True),
    ("best-residual-10m", "residual-t0.5-std0.1", "residual", RESIDUAL, False),
    ("best-residual-charge-10m", "residual-t0.5-c3", "residual, c 3", RESIDUAL, False),
    ("best-residual-charge2-10m", "residual-t0.5-c10", "residual, c 10", RESIDUAL, True),
    ("best-residual-100m", "residual-t0.5", "residual, 100 M", RESIDUAL, True),
    ("best-residual-100m", "residual-t0.5-c3", "residual, c 3, 100 M", RESIDUAL, False),
    ("best-residual-c10-100m", "residual-t0.5-c10", "residual, c 10, 100 M", RESIDUAL, False),
    ("best-std-100m", "std0.5-to-0.05", "best, std 0.5 to 0.05", BUDGET, False),
    ("best-efficient-10m", "efficient-power0.01", "on efficient, power 0.01", EFFICIENT, False),
    ("best-efficient-10m", "efficient-power0.02-c3", "on efficient, power 0.02, c 3", EFFICIENT, False),
    ("best-efficient-charge-10m", "efficient-power0.01-c1", "on efficient, power 0.01, c 1", EFFICIENT, False),
    ("best-efficient-power-10m", "efficient-power0.03-c1", "on efficient, power 0.03, c 1", EFFICIENT, True),
    ("best-efficient-power-10m", "efficient-power0.03-c0.5", "on efficient, power 0.03, c 0.5", EFFICIENT, False),
    ("best-efficient-100m", "efficient-power0.03-c1", "on efficient, c 1, 100 M", EFFICIENT, False),
    ("best-efficient-100m", "efficient-power0.03-c0.5", "earlier best (on efficient, c 0.5, 100 M)", EFFICIENT, True),
    ("best-noise-charge-10m", "noise1-c2", "noise, c 2", NOISE, False),
    ("best-noise-levers-10m", "noise1-c4", "noise, c 4", NOISE, False),
    ("best-noise-levers-10m", "noise1-c2-rotor2", "noise, c 2, rotor change 2", NOISE, False),
    ("best-noise-levers-10m", "noise1-c2-power0.02", "noise, c 2, power 0.02", NOISE, False),
    ("best-noise-power-100m", "noise1-c2-power0.01", "noise, c 2, power 0.01, 100 M", NOISE, False),
    ("best-noise-mix-10m", "noise1-c2-power0.01", "previous best (noise, c 2, power 0.01)", NOISE, True),
    ("best-noise-rate-10m", "mr-lr1e-4-std0.05-c3", "gyro, 10 M", GYRO, False),
    ("best-gyro-budget", "4m", "gyro, 4 M", GYRO, False),
    ("best-gyro-budget", "5m", "gyro, 5 M", GYRO, False),
    ("best-gyro-budget-power", "4m-power0.03", "gyro, 4 M, power 0.03", GYRO, False),
    ("best-gyro-budget-power", "5m-power0.03", "best (gyro, 5 M, power 0.03)", GYRO, True),
]
# Each family's colour and marker, in the legend's order.
FAMILIES = [
    (PAPER_METHOD, "tab:blue", "o"),
    (GYMFC, "tab:orange", "s"),
    (POWER, "tab:purple", "^"),
    (GYMFC_POWER, "tab:red", "v"),
    (WIDE, "tab:gray", "P"),
    (BUDGET, "tab:green", "*"),
    (RESIDUAL, "tab:brown", "X"),
    (EFFICIENT, "tab:cyan", "X"),
    (NOISE, "tab:olive", "D"),
    (GYRO, "tab:pink", "D"),
]
# The points named on the motor-change panel, where the rest crowd.
MOTOR_LABELS = {"paper", "eeac", "gymfc-ppo", "first best (power 0.05, 100 M)", "residual, c 10", "residual, 100 M",
                "earlier best (on efficient, c 0.5, 100 M)", "previous best (noise, c 2, power 0.01)",
                "best (gyro, 5 M, power 0.03)"}
# The PID's gains around lower base duties (configs/pid-low-throttle.toml,
# the same episodes; README, "Where the goal sits"): base duty, MAE, energy.
PID_BASE = [(0.5, 0.376, 1.00), (0.4, 0.379, 0.81), (0.3, 0.388, 0.72), (0.25, 0.395, 0.70)]
# The same PIDs' mean motor change on those episodes, over the PID's at 0.5
# (`eeac eval --controller pid --suite ep --episodes 20 --seed 1000003
# --actuator-noise off`: 15.14 RPM/step at 0.5, 15.44 at 0.25).
PID_BASE_MOTOR = [1.00, None, None, 15.44 / 15.14]
# The gains of `eeac tune-pid --start iris --episodes 16 --seed 1` at the same
# base duties (experiments/best-heldout/pid-tuned-*.toml), on the same
# episodes: base duty, MAE, energy (both over the iris PID's at 0.5).
PID_TUNED = [(0.5, 0.3632, 1.025), (0.4, 0.3643, 0.846), (0.3, 0.3685, 0.754), (0.25, 0.3703, 0.732)]
# The efficient PID (configs/pid-efficient.toml, experiments/pid-search) on
# the same episodes: MAE, energy, motor change over the iris PID's at 0.5.
PID_EFFICIENT = (0.967, 0.685, 0.916)


def point(sweep, name):
    rows = list(csv.DictReader(open(os.path.join(SWEEPS, sweep, "results.csv"))))
    sel = [r for r in rows if r["suite"] == "ep" and r["actuator_noise"] == "off"]
    pid = [r for r in sel if r["controller"] == "pid"][0]
    pol = [r for r in sel if r["controller"] == "policy" and r["name"] == name]
    assert len(pol) >= 3, (sweep, name, len(pol))
    mae = [float(r["mae_rad_s"]) / float(pid["mae_rad_s"]) for r in pol]
    energy = [float(r["energy_mech_j"]) / float(pid["energy_mech_j"]) for r in pol]
    motor = [float(r["mean_motor_delta_rpm"]) / float(pid["mean_motor_delta_rpm"]) for r in pol]
    return (statistics.mean(mae), statistics.stdev(mae), statistics.mean(energy), statistics.stdev(energy),
            statistics.mean(motor), statistics.stdev(motor), len(pol))


def main():
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(16, 6.5), gridspec_kw={"width_ratios": [9, 7]})
    bx.add_patch(plt.Rectangle((0.5, 0.8), 0.5, 0.2, color="tab:green", alpha=0.15, lw=0))
    bx.text(0.53, 0.83, "the goal:\nMAE ≤ PID,\nmotor change ≤ PID", fontsize=8, color="darkgreen")
    ax.add_patch(plt.Rectangle((0.45, 0.8), 0.25, 0.2, color="tab:green", alpha=0.15, lw=0))
    ax.text(0.47, 0.83, "the goal:\nMAE ≤ PID,\nenergy ≤ 0.7 × PID", fontsize=8, color="darkgreen")
    rows = []
    for family, color, marker in FAMILIES:
        first = True
        for sweep, name, label, fam, note in POINTS:
            if fam != family:
                continue
            m, ms, e, es, d, ds, n = point(sweep, name)
            rows.append((label, sweep, name, n, m, ms, e, es, d, ds))
            ax.errorbar(e, m, xerr=es, yerr=ms, fmt=marker, color=color, ms=6, capsize=2, lw=0.8,
                        label=family if first else None)
            bx.errorbar(d, m, xerr=ds, yerr=ms, fmt=marker, color=color, ms=6, capsize=2, lw=0.8)
            first = False
            if note:
                # Labels to the upper right, except where the points crowd.
                below = label in ("eeac-low-energy", "gymfc-ppo + power 0.03")
                ax.annotate(label, (e, m), textcoords="offset points", xytext=(-4, -12) if below else (6, 5),
                            ha="right" if below else "left", fontsize=8)
                if label in MOTOR_LABELS:
                    bx.annotate(label, (d, m), textcoords="offset points", xytext=(6, -10 if label == "first best (power 0.05, 100 M)" else 4),
                                fontsize=8)
    pe = [p[2] for p in PID_BASE]
    pm = [p[1] / PID_BASE[0][1] for p in PID_BASE]
    ax.plot(pe, pm, "D-", color="black", ms=5, lw=1, label="PID (iris gains) at base duty 0.5, 0.4, 0.3, 0.25")
    te = [p[2] for p in PID_TUNED]
    tm = [p[1] / PID_BASE[0][1] for p in PID_TUNED]
    ax.plot(te, tm, "d--", color="dimgray", ms=5, lw=1, label="PID, tuned gains (eeac tune-pid), same base duties")
    bx.plot([PID_BASE_MOTOR[0]], [1.0], "D", color="black", ms=5)
    bx.plot([PID_BASE_MOTOR[3]], [PID_BASE[3][1] / PID_BASE[0][1]], "D", color="black", ms=5)
    bx.annotate("PID 0.5", (PID_BASE_MOTOR[0], 1.0), textcoords="offset points", xytext=(6, -10), fontsize=8)
    bx.annotate("PID 0.25", (PID_BASE_MOTOR[3], PID_BASE[3][1] / PID_BASE[0][1]), textcoords="offset points",
                xytext=(6, 3), fontsize=8)
    em, ee, ed = PID_EFFICIENT
    ax.plot([ee], [em], "*", color="black", ms=11, label="the efficient PID (command-limited, searched)")
    bx.plot([ed], [em], "*", color="black", ms=11)
    bx.annotate("efficient PID", (ed, em), textcoords="offset points", xytext=(-8, -12), ha="right", fontsize=8)
    motor_axes(bx, (0.5, 3.0), (0.78, 2.1), "the same points: tracking against motor change")
    ax.axhline(1.0, color="gray", lw=0.6, ls=":")
    ax.axvline(0.7, color="gray", lw=0.6, ls=":")
    ax.set_xscale("log")
    ax.set_xticks([0.5, 0.7, 1, 1.5, 2, 3])
    ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.get_xaxis().set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlim(0.45, 4)
    ax.set_ylim(0.78, 2.1)
    ax.set_xlabel("shaft energy per ep episode / PID's (log scale)")
    ax.set_ylabel("ep MAE / PID's (actuator noise off)")
    ax.set_title("10 M steps unless named, 3-5 training seeds per point (mean ± std), sweep episodes of seed 1 000 003", fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(os.path.join(HERE, f"frontier.{ext}"), dpi=130)
    corner(rows)
    with open(os.path.join(HERE, "frontier.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["label", "sweep", "point", "seeds", "mae_over_pid", "mae_std", "energy_over_pid", "energy_std",
                    "motor_change_over_pid", "motor_change_std"])
        for r in rows:
            w.writerow([r[0], r[1], r[2], r[3]] + [f"{x:.4f}" for x in r[4:]])


def motor_axes(ax, xlim, ylim, title):
    """Limits, labels, the PID's lines and the grid of an MAE-motor change plane."""
    ax.axhline(1.0, color="gray", lw=0.6, ls=":")
    ax.axvline(1.0, color="gray", lw=0.6, ls=":")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_xlabel("mean motor change per ep episode / PID's")
    ax.set_ylabel("ep MAE / PID's (actuator noise off)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, lw=0.3)


def corner(rows):
    """The goal's corner of the motor-change panel, zoomed: filled markers
    spend at most 0.7x the PID's energy, hollow ones more. Writes corner.png
    and corner.svg."""
    fig, ax = plt.subplots(figsize=(13, 6.5))
    ax.add_patch(plt.Rectangle((0.8, 0.9), 0.2, 0.1, color="tab:green", alpha=0.15, lw=0))
    ax.text(0.81, 0.905, "the goal: MAE ≤ PID, motor change ≤ PID\n(and energy ≤ 0.7 × PID: filled markers)",
            fontsize=8, color="darkgreen")
    families = {fam: (c, m) for fam, c, m in FAMILIES if fam in (GYMFC, GYMFC_POWER, BUDGET, RESIDUAL, EFFICIENT, NOISE, GYRO)}
    family_of = {(sweep, name): fam for sweep, name, _, fam, _ in POINTS}
    named = {"first best (power 0.05, 100 M)", "residual, 100 M", "best, std 0.5 to 0.05",
             "on efficient, power 0.03, c 1", "on efficient, power 0.01, c 1", "on efficient, power 0.02, c 3",
             "on efficient, c 1, 100 M", "earlier best (on efficient, c 0.5, 100 M)", "noise, c 4",
             "previous best (noise, c 2, power 0.01)",
             "best (gyro, 5 M, power 0.03)"}
    shown = set()
    for label, sweep, name, n, m, ms, e, es, d, ds in rows:
        fam = family_of[(sweep, name)]
        if fam not in families or not (0.8 <= d <= 1.9 and 0.9 <= m <= 1.15):
            continue
        color, marker = families[fam]
        ax.errorbar(d, m, xerr=ds, yerr=ms, fmt=marker, ms=8, capsize=2, lw=0.8, color=color,
                    mfc=color if e <= 0.7 else "white", label=fam if fam not in shown else None)
        shown.add(fam)
        if label in named:
            ax.annotate(f"{label} ({e:.2f}× energy)", (d, m), textcoords="offset points", xytext=(7, 3), fontsize=7)
    em, ee, ed = PID_EFFICIENT
    ax.plot([ed], [em], "*", color="black", ms=12, label="the efficient PID (command-limited, searched)")
    ax.annotate(f"efficient PID ({ee:.2f}× energy)", (ed, em), textcoords="offset points", xytext=(7, -10), fontsize=7)
    ax.plot([PID_BASE_MOTOR[0]], [1.0], "D", color="black", ms=6, label="the iris PID at base duty 0.5 and 0.25")
    ax.plot([PID_BASE_MOTOR[3]], [PID_BASE[3][1] / PID_BASE[0][1]], "D", color="black", ms=6)
    ax.annotate("PID 0.25 (0.70× energy)", (PID_BASE_MOTOR[3], PID_BASE[3][1] / PID_BASE[0][1]),
                textcoords="offset points", xytext=(7, 3), fontsize=7)
    motor_axes(ax, (0.8, 1.9), (0.9, 1.15),
               "the goal's corner: sweep episodes of seed 1 000 003, 3 training seeds per point")
    ax.legend(loc="upper left", fontsize=7, bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(os.path.join(HERE, f"corner.{ext}"), dpi=130)


if __name__ == "__main__":
    main()
