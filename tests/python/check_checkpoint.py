"""Recomputes an eeac checkpoint's deterministic actions with numpy.

usage: check_checkpoint.py CHECKPOINT CASES.json

CASES.json holds {"obs": [[7 floats], ...], "actions": [[4 floats], ...]}:
raw observations and the actions the Rust policy produced for them. The
script loads the checkpoint with the `safetensors` package only (no eeac
code), evaluates the network as documented in the README, and exits non-zero
if any action differs by more than 1e-5.
"""

import json
import sys
import tomllib

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file


def main() -> int:
    path, cases_path = sys.argv[1], sys.argv[2]
    tensors = load_file(path)
    with safe_open(path, framework="np") as f:
        meta = f.metadata()
    assert meta["format"] == "eeac-checkpoint", meta.get("format")
    config = tomllib.loads(meta["config"])
    head = config["ppo"]["head"]
    obs_norm = config["ppo"]["obs_norm"]

    cases = json.load(open(cases_path))
    obs = np.asarray(cases["obs"], dtype=np.float64)
    want = np.asarray(cases["actions"], dtype=np.float64)

    x = obs
    if obs_norm:
        mean = tensors["obs_norm.mean"].astype(np.float64)
        var = tensors["obs_norm.var"].astype(np.float64)
        x = np.clip((obs - mean) / np.sqrt(var + 1e-8), -10.0, 10.0)
    h = x
    for layer in range(3):
        w = tensors[f"policy.fc{layer}.weight"].astype(np.float64)
        b = tensors[f"policy.fc{layer}.bias"].astype(np.float64)
        h = h @ w.T + b
        if layer < 2:
            h = np.tanh(h)
    got = 1.0 / (1.0 + np.exp(-h)) if head == "sigmoid" else h
    assert tensors["policy.log_std"].shape == (4,)
    err = np.max(np.abs(got - want))
    print(f"{len(obs)} observations, head {head}, obs_norm {obs_norm}: max |numpy - rust| = {err:.3g}")
    return 0 if err <= 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
