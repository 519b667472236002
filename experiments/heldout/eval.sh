#!/usr/bin/env bash
# Evaluates the newest checkpoint of each training run on episodes that no
# sweep, screen or checkpoint selection has seen, next to the PID.
#
#   experiments/heldout/eval.sh SEED OUT.csv NAME=SWEEP_POINT_DIR ...     # EEAC=path/to/eeac
#
# SWEEP_POINT_DIR is a point's directory of an `eeac sweep` (its runs s1, s2,
# s3). Every run is evaluated on 20 episodes of seed SEED, on `ep`, `step`
# and `hold`, actuator noise off and on; the PID on the same episodes. A run
# flies in its own configuration with the default `[task]` (`--default-task`,
# as `eeac sweep` evaluates): a run trained on other episodes (0.5 s `ep`,
# say) is scored on the same episodes as every other. One row per
# evaluation: name, training seed, suite, noise, controller, MAE
# (rad/s), shaft energy (J per episode), mean motor change (RPM/step).
set -euo pipefail
seed=$1 out=$2
shift 2
eeac=${EEAC:-eeac}
row() { # name training-seed suite noise controller-args...
    local name=$1 s=$2 suite=$3 noise=$4 kind=policy
    shift 4
    [ "$name" = PID ] && kind=pid
    "$eeac" eval "$@" --suite "$suite" --actuator-noise "$noise" --episodes 20 --seed "$seed" --json |
        python3 -c "import json, sys; m = json.load(sys.stdin)['summary']; print('$name,$s,$suite,$noise,$kind,%f,%f,%f' % (m['mae_rad_s'], m['energy_mech_j'], m['mean_motor_delta_rpm']))" >>"$out"
}
echo "name,seed,suite,noise,controller,mae,energy,dmotor" >"$out"
for suite in ep step hold; do
    for noise in off on; do
        row PID 0 "$suite" "$noise" --controller pid
        for point in "$@"; do
            for run in "${point#*=}"/s*; do
                row "${point%%=*}" "${run##*/s}" "$suite" "$noise" --controller latest --run "$run" --default-task
            done
        done
    done
done
