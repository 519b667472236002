//! A trained policy as one C99 header and one source file.
//!
//! The source holds the weights as `static const float` arrays and
//! `void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], float duty[4])`:
//! plain C99, no allocation, no state, nothing from libm but `tanhf` (and
//! `expf` for the sigmoid head), so it builds for a microcontroller as for
//! a PC. Its arithmetic is eeac's own, operation for operation: the
//! normalisation as `(o − mean) · inv_std` with eeac's `f32` coefficients,
//! each layer's sum started at the bias and taken over the inputs in order,
//! the sigmoid input clamped to ±15 and the result clipped to [0, 1]. Where
//! it differs is the hidden activation: eeac trains and evaluates with a
//! rational approximation of tanh (within 5.5e-8 of the exact value), the C
//! file calls the C library's `tanhf`. Compiled without `-ffast-math` and
//! with contraction off (`-std=c99` implies `-ffp-contract=off` on GCC),
//! that is the only source of difference.
//!
//! Every weight is printed in the shortest decimal form that reads back to
//! the same `float`, so the arrays hold the checkpoint's values exactly.
//!
//! When the run observes more than the paper's 7 values (the error integral,
//! the previous duty, past frames, the gyro's rate), the files also declare
//! `eeac_policy_state` with `eeac_policy_reset` and `eeac_policy_step`,
//! which keep exactly the state the simulator keeps: the caller passes the
//! 7 base values each control period and the function builds the rest. A
//! policy that reads the gyro's rate (`obs.measured_rate`) has it passed
//! beside them (`const float rate[3]`, the reading the rate error is taken
//! from), and the header says where it sits in the observation
//! (`EEAC_POLICY_RATE_AT`). The duty residual (`obs.duty_residual`) needs
//! the motor model, which these files do not carry: such a policy exports
//! as ONNX only.
//!
//! A recurrent policy (`ppo.recurrent = "gru"`) has a state of its own, the
//! GRU's `h` (`EEAC_POLICY_H_DIM` floats): `eeac_policy` then takes it and
//! gives the next one, `void eeac_policy(const float obs[], const float
//! h_in[], float duty[], float h_out[])` (`h_out` may be `h_in`), and the
//! files always declare `eeac_policy_state`, whose `h` `eeac_policy_reset`
//! zeroes and `eeac_policy_step` advances: the state eeac's evaluator
//! keeps, zero at the start of every episode. The cell is computed as
//! `common/src/nn/gru.rs` computes it, operation for operation: both
//! projections started at their biases, the gates `1 / (1 + expf(−a))`
//! (the C library's `expf`, which eeac calls too), the candidate with
//! `tanhf` (where eeac has its rational tanh), and `(1 − z)·n + z·h`.
//!
//! A residual policy (`residual.enabled`) carries its PID: `eeac_policy`
//! then also takes the target rate in force (`const double target[3]`,
//! rad/s) and the PID's state (`const double pid_in[EEAC_POLICY_PID_DIM]`)
//! and gives the next state (`double pid_out[]`, which may be `pid_in`), in
//! the layout of [`super::model::PID_STATE_DIM`]; `eeac_policy_state`
//! holds it as `pid`, and `eeac_policy_step` takes the target too. The PID
//! is the static function `residual_pid`, `common/src/pid.rs`'s step
//! written out in `double`, operation for operation: the rate error and the
//! measured rate `target − error` in deg/s, the derivative on the measured
//! rate, the clamped integral, the command limit, the mixer with its yaw
//! bisection (40 rounds) and its throttle shift, and the conditional
//! integration; its duty is rounded to `float` and the network's output
//! added to it in `float` before the clip to [0, 1], as the simulator adds
//! them. Compiled without contraction, the PID's duty and state are eeac's
//! bit for bit.

use std::fmt::Write as _;

use eeac_common::nn::Head;
use eeac_common::observation::BASE_OBS_DIM;

use super::model::{PID_STATE_DIM, PolicyModel, ResidualPid};

/// The two generated files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CFiles {
    /// The header, `<name>.h`.
    pub header: String,
    /// The source, `<name>.c`, which includes the header by its file name.
    pub source: String,
}

/// `v` as a C `float` literal that reads back to exactly `v`.
fn literal(v: f32) -> String {
    // `{:e}` prints the shortest digits that round-trip, with an exponent,
    // which C reads as a decimal floating constant.
    format!("{v:e}f")
}

/// `v` as a C `double` literal that reads back to exactly `v`; an
/// infinity as `HUGE_VAL` (`math.h`).
fn literal_f64(v: f64) -> String {
    match v {
        f64::INFINITY => "HUGE_VAL".to_owned(),
        f64::NEG_INFINITY => "-HUGE_VAL".to_owned(),
        v => format!("{v:e}"),
    }
}

/// A `static const double NAME[3]` definition of a per-axis constant.
fn axes_f64(name: &str, values: [f64; 3]) -> String {
    format!("static const double {name}[3] = {{{}}};", values.map(literal_f64).join(", "))
}

/// A C array initialiser of `values`, `per_line` to a line, indented.
fn initialiser(values: &[f32], per_line: usize, indent: &str) -> String {
    values
        .chunks(per_line)
        .map(|row| format!("{indent}{}", row.iter().map(|&v| literal(v)).collect::<Vec<_>>().join(", ")))
        .collect::<Vec<_>>()
        .join(",\n")
}

/// The comment block at the top of both files: provenance, sizes, cost.
fn preamble(model: &PolicyModel) -> String {
    let (flops, tanh_calls, exp_calls) = model.flops();
    let dim = model.obs_dim();
    let hidden: Vec<usize> = model.layers[..model.layers.len() - 1].iter().map(|l| l.n_out).collect();
    let norm_floats = if model.norm.is_some() { 2 * dim } else { 0 };
    let const_bytes = 4 * (model.num_params() + norm_floats);
    // Locals of eeac_policy: the normalised input and the two hidden layers
    // (the loop counters and accumulators live in registers or a few words);
    // a GRU adds its two projections and the new state.
    let gru_floats = model.gru.as_ref().map_or(0, |g| 7 * g.hidden);
    let stack_bytes = 4 * (dim + gru_floats + hidden.iter().sum::<usize>() + 4);
    let activation = if model.head == Head::Sigmoid || model.gru.is_some() { "tanhf and expf" } else { "tanhf" };
    let calls = if exp_calls > 0 {
        format!("{tanh_calls} calls of tanhf and {exp_calls} of expf")
    } else {
        format!("{tanh_calls} calls of tanhf")
    };
    let mut s = String::new();
    let _ = writeln!(s, "/*");
    let _ = writeln!(s, " * eeac rate-controller policy, generated by `eeac export --format c`.");
    let _ = writeln!(s, " *");
    let _ = writeln!(
        s,
        " * Source: {} (run {}, step {}, policy version {})",
        model.source, model.run_id, model.step, model.policy_version
    );
    let _ = writeln!(s, " * tensors_sha256: {}", model.tensors_sha256);
    let _ = writeln!(s, " *");
    match &model.gru {
        None => {
            let _ = writeln!(
                s,
                " * eeac_policy maps the raw observation (EEAC_POLICY_OBS_DIM = {dim} floats) to the deterministic PWM duty"
            );
            let _ = writeln!(
                s,
                " * of the four motors in [0, 1]; normalisation and head are built in. Observation layout:"
            );
        }
        Some(g) => {
            let _ = writeln!(
                s,
                " * eeac_policy maps the raw observation (EEAC_POLICY_OBS_DIM = {dim} floats) and the recurrent state"
            );
            let _ = writeln!(
                s,
                " * h_in (EEAC_POLICY_H_DIM = {} floats) to the deterministic PWM duty of the four motors in [0, 1]",
                g.hidden
            );
            let _ =
                writeln!(s, " * and the next state h_out; normalisation and head are built in. Observation layout:");
        }
    }
    for line in model.obs_layout().lines() {
        let _ = writeln!(s, " *   {line}");
    }
    if let Some(layout) = model.state_layout() {
        let _ = writeln!(s, " * State layout:");
        let _ = writeln!(s, " *   {layout}.");
        let _ = writeln!(
            s,
            " * eeac_policy_step keeps it in an eeac_policy_state, which eeac_policy_reset zeroes at each episode start."
        );
    }
    if let Some(pid) = &model.residual {
        s.push_str(&residual_preamble(model, pid));
    }
    let _ = writeln!(s, " *");
    let _ = writeln!(
        s,
        " * Network: {dim} -> {}{} -> 4, {}, {} head{}.",
        model.gru.as_ref().map_or_else(String::new, |g| format!("GRU {} -> ", g.hidden)),
        hidden.iter().map(ToString::to_string).collect::<Vec<_>>().join(" -> "),
        if model.gru.is_some() {
            "a GRU (PyTorch's nn.GRU cell) then a tanh hidden layer"
        } else {
            "tanh hidden layers"
        },
        if model.head == Head::Sigmoid { "sigmoid (input clamped to +-15)" } else { "linear" },
        if model.norm.is_some() { ", inputs normalised as clip((o - mean) * inv_std, -10, 10)" } else { "" }
    );
    let _ = writeln!(
        s,
        " * Flash: {const_bytes} bytes of constant data ({} parameters{}), plus the code.",
        model.num_params(),
        if model.norm.is_some() { format!(" and {norm_floats} normaliser coefficients") } else { String::new() }
    );
    match &model.gru {
        None => {
            let _ = writeln!(
                s,
                " * RAM: no static data; per call {stack_bytes} bytes of stack for the normalised input and the hidden"
            );
            let _ = writeln!(
                s,
                " *   activations, plus the compiler's spills (gcc -fstack-usage reports the total){}.",
                if model.has_state() { "; the caller owns one eeac_policy_state (sizeof it)" } else { "" }
            );
        }
        Some(g) => {
            let _ = writeln!(
                s,
                " * RAM: no static data; per call {stack_bytes} bytes of stack for the normalised input, the GRU's"
            );
            let _ = writeln!(
                s,
                " *   projections and the hidden activations, plus the compiler's spills (gcc -fstack-usage reports the"
            );
            let _ = writeln!(
                s,
                " *   total); the caller keeps the recurrent state ({} bytes), in one eeac_policy_state (sizeof it).",
                4 * g.hidden
            );
        }
    }
    let _ = writeln!(s, " * Cost per call: {flops} floating-point operations (a multiply and an add per weight) and");
    let _ = writeln!(s, " *   {calls}. No allocation; nothing from libm but {activation}.");
    let _ = writeln!(s, " *");
    if model.residual.is_some() {
        let (base, round) = PID_OPERATIONS;
        let _ = writeln!(
            s,
            " * The residual PID adds {} bytes of double constants and {} bytes of stack (residual_pid's locals and",
            8 * pid_constants(model),
            8 * PID_LOCALS + 4 * 4
        );
        let _ = writeln!(
            s,
            " *   its duty), and costs {base} double-precision operations per call, {} more on a step whose yaw the",
            40 * round + 12
        );
        let _ = writeln!(
            s,
            " *   mixer cuts (40 bisection rounds); the caller keeps its state ({} bytes).",
            8 * PID_STATE_DIM
        );
    }
    let _ =
        writeln!(s, " * Differences from eeac: eeac's own tanh is a rational approximation within 5.5e-8 of the exact");
    let _ = writeln!(s, " * value; this file calls tanhf. Build without -ffast-math so the sums keep their order.");
    if model.residual.is_some() {
        let _ = writeln!(
            s,
            " * The residual PID is eeac's arithmetic in double, operation for operation: its duty is eeac's exactly"
        );
        let _ = writeln!(s, " * when the compiler does not contract multiplies and adds (-std=c99 on gcc does not).");
    }
    let _ = writeln!(s, " */");
    s
}

/// Operations of `residual_pid` (additions, subtractions, multiplications
/// and divisions in `double`; comparisons not counted): those of every
/// step (13 per axis, 20 for the mixer's sums, one for the spread, 3 for
/// the throttle shift and 8 for the duties), and those of one bisection
/// round (2 for the yaw scale, 3 per motor, one for the spread), of which a
/// step whose yaw the mixer cuts runs 40 and then 12 for its duties.
const PID_OPERATIONS: (usize, usize) = (3 * 13 + 20 + 1 + 3 + 8, 2 + 4 * 3 + 1);

/// `double` locals of `residual_pid`: the error, the measured rate, the
/// integral and the command per axis, the roll-and-pitch part, the mixed
/// change and a bisection trial per motor, and ten scalars.
const PID_LOCALS: usize = 4 * 3 + 3 * 4 + 10;

/// `double` constants of the residual PID: P, I, D and the integral bound
/// per axis, the command limit per axis if any, the mixer's 12 signs, and
/// the output scale, the base duty and degrees per radian.
fn pid_constants(model: &PolicyModel) -> usize {
    let limit = model.residual.as_ref().and_then(|p| p.gains.command_limit).map_or(0, |_| 3);
    4 * 3 + limit + 12 + 3
}

/// The comment lines that say what a residual policy's PID is and what its
/// inputs and state are.
fn residual_preamble(model: &PolicyModel, pid: &ResidualPid) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        " * A residual policy: the duty is clip(u + a, 0, 1) per motor, u the duty of the PID below (computed in"
    );
    let _ = writeln!(
        s,
        " * double, rounded to float) and a the network's output, so eeac_policy also takes the target rate in force"
    );
    let _ = writeln!(
        s,
        " * and the PID's state pid_in (EEAC_POLICY_PID_DIM = {PID_STATE_DIM} doubles) and gives its next state pid_out."
    );
    if let Some(target) = model.target_layout() {
        let _ = writeln!(s, " * Target:\n *   {target}.");
    }
    if let Some(layout) = model.pid_state_layout() {
        let _ = writeln!(s, " * PID state layout:\n *   {layout}.");
    }
    let _ = writeln!(s, " * Residual PID:\n *   {}.", pid.describe());
    s
}

/// The state struct's fields and the reset and step functions' bodies,
/// when the caller keeps state: the observation's extensions, the
/// recurrent state, or both.
struct Stateful {
    /// Fields of `eeac_policy_state`.
    fields: String,
    /// Body of `eeac_policy_reset`.
    reset: String,
    /// Body of `eeac_policy_step`.
    step: String,
}

fn stateful(model: &PolicyModel) -> Stateful {
    // The network's own state, if any, then a residual PID's beside it.
    let mut st = if model.has_obs_extensions() || model.gru.is_some() {
        network_state(model)
    } else {
        Stateful { fields: String::new(), reset: String::new(), step: policy_call(model, "base_obs") }
    };
    if model.residual.is_some() {
        st.fields.push_str(
            "    /* The residual PID's state (layout above): 0 after eeac_policy_reset, then what the last step left. */\n    double pid[EEAC_POLICY_PID_DIM];\n",
        );
        st.reset.push_str("    for (k = 0; k < EEAC_POLICY_PID_DIM; ++k) {\n        state->pid[k] = 0.0;\n    }\n");
    }
    st
}

/// The line of `eeac_policy_step` that calls `eeac_policy` on the
/// observation `x`, with the state in `state` the model takes and gives:
/// the GRU's `h`, and a residual PID's target and `pid`.
fn policy_call(model: &PolicyModel, x: &str) -> String {
    let h = if model.gru.is_some() { "state->h, " } else { "" };
    let (pid_in, pid_out) = if model.residual.is_some() { ("target, state->pid, ", ", state->pid") } else { ("", "") };
    let h_out = if model.gru.is_some() { ", state->h" } else { "" };
    format!("    eeac_policy({x}, {h}{pid_in}duty{h_out}{pid_out});\n")
}

/// [`Stateful`] for the network's state: the observation's extensions,
/// the recurrent state, or both.
fn network_state(model: &PolicyModel) -> Stateful {
    let Some(g) = &model.gru else { return extensions(model) };
    let h = g.hidden;
    let field = format!(
        "    /* The GRU's state: 0 after eeac_policy_reset, then the state the last step left ({h} values). */\n    float h[EEAC_POLICY_H_DIM];\n"
    );
    let zero = "    for (k = 0; k < EEAC_POLICY_H_DIM; ++k) {\n        state->h[k] = 0.0f;\n    }\n";
    if !model.has_obs_extensions() {
        return Stateful { fields: field, reset: zero.to_owned(), step: policy_call(model, "base_obs") };
    }
    let mut st = extensions(model);
    st.fields.push_str(&field);
    st.reset.push_str(zero);
    st
}

/// [`Stateful`] for the observation's extensions alone.
fn extensions(model: &PolicyModel) -> Stateful {
    let o = &model.obs;
    let base = BASE_OBS_DIM;
    let mut fields = String::from(
        "    /* 0 after eeac_policy_reset: the next step is the first of an episode. */\n    int started;\n",
    );
    let mut first = String::new();
    let mut later = String::new();
    let mut assemble = format!("    for (k = 0; k < {base}; ++k) {{\n        obs[k] = base_obs[k];\n    }}\n");
    if let Some(at) = o.integral_at() {
        fields.push_str(
            "    /* Integral of the rate error, rad, per axis (double, as the simulator keeps it). */\n    double error_integral_rad[3];\n",
        );
        let lim = o.integral_limit_rad;
        let integrate = format!(
            "double v = state->error_integral_rad[k] + (double)base_obs[k] * EEAC_POLICY_DT_S;\n            state->error_integral_rad[k] = v < -{lim:?} ? -{lim:?} : (v > {lim:?} ? {lim:?} : v);"
        );
        match o.integral_band_rad_s {
            None => {
                let _ = write!(later, "        for (k = 0; k < 3; ++k) {{\n            {integrate}\n        }}\n");
            }
            Some(band) => {
                // Conditional integration: only while the error is inside
                // the band (no libm: two comparisons).
                let integrate = integrate.replace("\n            ", "\n                ");
                let _ = write!(
                    later,
                    "        for (k = 0; k < 3; ++k) {{\n            if ((double)base_obs[k] >= -{band:?} && (double)base_obs[k] <= {band:?}) {{\n                {integrate}\n            }}\n        }}\n"
                );
            }
        }
        let _ = write!(
            assemble,
            "    for (k = 0; k < 3; ++k) {{\n        obs[{at} + k] = (float)state->error_integral_rad[k];\n    }}\n"
        );
    }
    if let Some(at) = o.previous_action_at() {
        fields.push_str(
            "    /* The duty returned at the previous step (0 before the first). */\n    float previous_duty[4];\n",
        );
        let _ = write!(
            assemble,
            "    for (k = 0; k < 4; ++k) {{\n        obs[{at} + k] = state->previous_duty[k];\n    }}\n"
        );
    }
    if let Some(at) = o.measured_rate_at() {
        let _ = write!(assemble, "    for (k = 0; k < 3; ++k) {{\n        obs[{at} + k] = rate[k];\n    }}\n");
    }
    let h = o.history;
    if h > 0 {
        let at = o.history_at();
        let _ = write!(
            fields,
            "    /* The base observations of the {h} previous steps, newest first. */\n    float history[{h}][{base}];\n    /* The base observation of the last step. */\n    float last_obs[{base}];\n"
        );
        let _ = write!(
            first,
            "        for (f = 0; f < {h}; ++f) {{\n            for (k = 0; k < {base}; ++k) {{\n                state->history[f][k] = base_obs[k];\n            }}\n        }}\n"
        );
        let _ = write!(
            later,
            "        for (f = {h} - 1; f > 0; --f) {{\n            for (k = 0; k < {base}; ++k) {{\n                state->history[f][k] = state->history[f - 1][k];\n            }}\n        }}\n        for (k = 0; k < {base}; ++k) {{\n            state->history[0][k] = state->last_obs[k];\n        }}\n"
        );
        let _ = write!(
            assemble,
            "    for (f = 0; f < {h}; ++f) {{\n        for (k = 0; k < {base}; ++k) {{\n            obs[{at} + f * {base} + k] = state->history[f][k];\n        }}\n    }}\n    for (k = 0; k < {base}; ++k) {{\n        state->last_obs[k] = base_obs[k];\n    }}\n"
        );
    }
    let mut reset = String::from("    state->started = 0;\n");
    if o.error_integral {
        reset.push_str("    for (k = 0; k < 3; ++k) {\n        state->error_integral_rad[k] = 0.0;\n    }\n");
    }
    if o.previous_action {
        reset.push_str("    for (k = 0; k < 4; ++k) {\n        state->previous_duty[k] = 0.0f;\n    }\n");
    }
    let mut step = String::new();
    let _ = writeln!(step, "    float obs[EEAC_POLICY_OBS_DIM];\n    int k;");
    if h > 0 {
        let _ = writeln!(step, "    int f;");
    }
    let _ = write!(
        step,
        "    if (!state->started) {{\n{first}        state->started = 1;\n    }} else {{\n{later}    }}\n"
    );
    step.push_str(&assemble);
    step.push_str(&policy_call(model, "obs"));
    if o.previous_action {
        step.push_str("    for (k = 0; k < 4; ++k) {\n        state->previous_duty[k] = duty[k];\n    }\n");
    }
    Stateful { fields, reset, step }
}

/// The header and source for `model`; the source includes `header_name`.
pub fn generate(model: &PolicyModel, header_name: &str) -> CFiles {
    let dim = model.obs_dim();
    let pre = preamble(model);
    let guard: String =
        header_name.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_uppercase() } else { '_' }).collect();
    let st = model.has_state().then(|| stateful(model));

    let mut h = pre.clone();
    let _ = write!(
        h,
        "#ifndef {guard}\n#define {guard}\n\n#ifdef __cplusplus\nextern \"C\" {{\n#endif\n\n\
         /* Values of the observation eeac_policy takes. */\n#define EEAC_POLICY_OBS_DIM {dim}\n\
         /* Motors, and so values of the duty. */\n#define EEAC_POLICY_ACT_DIM 4\n"
    );
    if let Some(g) = &model.gru {
        let _ = write!(
            h,
            "/* Values of the recurrent state eeac_policy takes (h_in) and gives (h_out). */\n#define EEAC_POLICY_H_DIM {}\n",
            g.hidden
        );
    }
    if model.residual.is_some() {
        let _ = write!(
            h,
            "/* Values of the residual PID's state eeac_policy takes (pid_in) and gives (pid_out). */\n#define EEAC_POLICY_PID_DIM {PID_STATE_DIM}\n"
        );
    }
    if st.is_some() {
        let _ = write!(
            h,
            "/* Values the caller passes to eeac_policy_step each control period: obs[0:7] above. */\n#define EEAC_POLICY_BASE_OBS_DIM {BASE_OBS_DIM}\n\
             /* The control period the policy was trained at, s: call eeac_policy_step at this rate. */\n#define EEAC_POLICY_DT_S {:?}\n",
            model.dt_s
        );
    }
    if let Some(at) = model.obs.measured_rate_at() {
        let _ = write!(
            h,
            "/* Where the gyro's rate, which eeac_policy_step takes as rate[3], sits in obs: obs[{at}:{}]. */\n#define EEAC_POLICY_RATE_AT {at}\n",
            at + 3
        );
    }
    if model.residual.is_some() {
        let _ = write!(h, "\n{};\n", residual_signature(model, true));
    } else if model.gru.is_none() {
        let _ = write!(
            h,
            "\n/* The deterministic duty of the four motors, each in [0, 1], for the raw observation obs\n   (layout above). Stateless, reentrant, no allocation. */\nvoid eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], float duty[EEAC_POLICY_ACT_DIM]);\n"
        );
    } else {
        let _ = write!(
            h,
            "\n/* One control period of the recurrent policy: the deterministic duty of the four motors, each in\n   \
             [0, 1], for the raw observation obs (layout above) and the state h_in, and the state h_out the next\n   \
             period passes as its h_in. h_in is all zeros at the first period of an episode. h_out may be h_in\n   \
             (the state is then advanced in place). Reentrant, no allocation. */\n\
             void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const float h_in[EEAC_POLICY_H_DIM],\n                 \
             float duty[EEAC_POLICY_ACT_DIM], float h_out[EEAC_POLICY_H_DIM]);\n"
        );
    }
    if let Some(st) = st.as_ref().filter(|_| model.residual.is_some()) {
        let _ = write!(
            h,
            "\n/* What the policy remembers between control periods, kept exactly as eeac keeps it:\n   \
             {}.\n   \
             One per controlled vehicle; the caller owns it. */\n\
             typedef struct {{\n{}}} eeac_policy_state;\n\n\
             /* Starts an episode (arming, or a new target sequence): call before the first step. */\n\
             void eeac_policy_reset(eeac_policy_state *state);\n\n\
             /* One control period: base_obs is obs[0:7] (rate error in rad/s, rotor speeds / omega_max){}\n   \
             and target the target rate in force (rad/s; obs[0:3] is target - gyro).\n   \
             {} come from state, which is then advanced. */\n\
             void eeac_policy_step(eeac_policy_state *state, const float base_obs[EEAC_POLICY_BASE_OBS_DIM],\n                      \
             {}float duty[EEAC_POLICY_ACT_DIM]);\n",
            match (model.gru.is_some(), model.has_obs_extensions()) {
                (false, false) => "its residual PID's state",
                (false, true) => "its residual PID's state and what its observation remembers",
                (true, false) => "its residual PID's state and its GRU's state",
                (true, true) => "its residual PID's state, its GRU's state and what its observation remembers",
            },
            st.fields,
            rate_comment(model),
            match (model.gru.is_some(), model.has_obs_extensions()) {
                (false, false) => "The PID's state",
                (false, true) => "The rest of the observation and the PID's state",
                (true, false) => "The recurrent state and the PID's state",
                (true, true) => "The rest of the observation, the recurrent state and the PID's state",
            },
            step_inputs(model)
        );
    } else if let Some(st) = &st {
        let (what, rest) = match (model.gru.is_some(), model.has_obs_extensions()) {
            (false, _) => (
                "What the observation remembers between control periods, kept exactly as the simulator\n   \
                 the policy was trained in keeps it.",
                "the rest of the observation comes from state, which is then advanced.",
            ),
            (true, false) => (
                "What the policy remembers between control periods, its GRU's state, kept exactly as\n   \
                 eeac keeps it.",
                "the recurrent state comes from state, which is then advanced.",
            ),
            (true, true) => (
                "What the policy remembers between control periods, its GRU's state and what its\n   \
                 observation remembers, kept exactly as the simulator the policy was trained in keeps them.",
                "the rest of the observation and the recurrent state come from state, which is then advanced.",
            ),
        };
        let _ = write!(
            h,
            "\n/* {what} One per controlled vehicle; the caller owns it. */\n\
             typedef struct {{\n{}}} eeac_policy_state;\n\n\
             /* Starts an episode (arming, or a new target sequence): call before the first step. */\n\
             void eeac_policy_reset(eeac_policy_state *state);\n\n\
             /* One control period: base_obs is obs[0:7] (rate error in rad/s, rotor speeds / omega_max){};\n   \
             {rest} */\n\
             void eeac_policy_step(eeac_policy_state *state, const float base_obs[EEAC_POLICY_BASE_OBS_DIM],\n                      {}float duty[EEAC_POLICY_ACT_DIM]);\n",
            st.fields,
            rate_comment(model),
            step_inputs(model)
        );
    }
    let _ = write!(h, "\n#ifdef __cplusplus\n}}\n#endif\n\n#endif\n");

    let mut c = pre;
    let _ = write!(c, "#include \"{header_name}\"\n\n#include <math.h>\n\n");
    if let Some(norm) = &model.norm {
        let _ = write!(
            c,
            "/* Normaliser: x = clip((obs - mean) * inv_std, -{clip}, {clip}). */\nstatic const float OBS_MEAN[{dim}] = {{\n{}\n}};\n\nstatic const float OBS_INV_STD[{dim}] = {{\n{}\n}};\n\n",
            initialiser(&norm.mean, 4, "    "),
            initialiser(&norm.inv_std, 4, "    "),
            clip = norm.clip,
        );
    }
    if let Some(g) = &model.gru {
        let g3 = 3 * g.hidden;
        let _ = write!(
            c,
            "/* GRU (PyTorch's nn.GRU cell): input weights [3H][in], gate blocks r, z, n from the top. */\n{}\n\n\
             /* Recurrent weights [3H][H], the same blocks. */\n{}\n\n\
             /* Input and recurrent biases [3H], the same blocks. */\n{}\n\n{}\n\n",
            matrix("GRU_W_IH", &g.w_ih, g3, g.n_in),
            matrix("GRU_W_HH", &g.w_hh, g3, g.hidden),
            vector("GRU_B_IH", &g.b_ih),
            vector("GRU_B_HH", &g.b_hh),
        );
    }
    for (l, layer) in model.layers.iter().enumerate() {
        let _ = write!(
            c,
            "/* Layer {l}: weights [out][in], then biases. */\n{}\n\n{}\n\n",
            matrix(&format!("FC{l}_WEIGHT"), &layer.weight, layer.n_out, layer.n_in),
            vector(&format!("FC{l}_BIAS"), &layer.bias),
        );
    }

    if let Some(pid) = &model.residual {
        c.push_str(&residual_pid(pid));
    }

    // The forward pass, layer by layer.
    let mut body = String::new();
    let mut buffers = vec![if model.gru.is_some() { "gru_h" } else { "x" }.to_owned()];
    for (l, layer) in model.layers.iter().enumerate().take(model.layers.len() - 1) {
        buffers.push(format!("h{l}"));
        let _ = writeln!(body, "    float h{l}[{}];", layer.n_out);
    }
    if let Some(g) = &model.gru {
        let _ = write!(
            body,
            "    float gi[{g3}];\n    float gh[{g3}];\n    float gru_h[{}];\n",
            g.hidden,
            g3 = 3 * g.hidden
        );
    }
    if model.residual.is_some() {
        let _ = writeln!(body, "    float pid_duty[EEAC_POLICY_ACT_DIM];");
    }
    let _ = write!(body, "    float x[{dim}];\n    int i;\n    int j;\n\n");
    if model.residual.is_some() {
        body.push_str(
            "    /* The residual PID's duty and next state; pid_in is read in full before pid_out is written. */\n    \
             residual_pid(obs, target, pid_in, pid_duty, pid_out);\n",
        );
    }
    match &model.norm {
        Some(norm) => {
            let clip = literal(norm.clip);
            let _ = write!(
                body,
                "    for (i = 0; i < {dim}; ++i) {{\n        float v = (obs[i] - OBS_MEAN[i]) * OBS_INV_STD[i];\n        x[i] = v < -{clip} ? -{clip} : (v > {clip} ? {clip} : v);\n    }}\n"
            );
        }
        None => {
            let _ = write!(body, "    for (i = 0; i < {dim}; ++i) {{\n        x[i] = obs[i];\n    }}\n");
        }
    }
    if let Some(g) = &model.gru {
        body.push_str(&gru_step(g.hidden, dim));
    }
    let last = model.layers.len() - 1;
    for (l, layer) in model.layers.iter().enumerate() {
        let input = &buffers[l];
        let assign = if l < last {
            format!("h{l}[j] = tanhf(acc);")
        } else {
            let head = match model.sigmoid_limit() {
                Some(limit) => {
                    let lim = literal(limit);
                    format!(
                        "acc = acc < -{lim} ? -{lim} : (acc > {lim} ? {lim} : acc);\n        acc = 1.0f / (1.0f + expf(-acc));\n        "
                    )
                }
                None => String::new(),
            };
            // A residual policy's output is a correction to the PID's duty,
            // added in float as the simulator adds it.
            let add = if model.residual.is_some() { "acc = pid_duty[j] + acc;\n        " } else { "" };
            format!("{head}{add}duty[j] = acc < 0.0f ? 0.0f : (acc > 1.0f ? 1.0f : acc);")
        };
        let _ = write!(
            body,
            "    for (j = 0; j < {}; ++j) {{\n        float acc = FC{l}_BIAS[j];\n        for (i = 0; i < {}; ++i) {{\n            acc += FC{l}_WEIGHT[j][i] * {input}[i];\n        }}\n        {assign}\n    }}\n",
            layer.n_out, layer.n_in
        );
    }
    let signature = if model.residual.is_some() {
        residual_signature(model, false)
    } else if model.gru.is_some() {
        "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const float h_in[EEAC_POLICY_H_DIM],\n                 float duty[EEAC_POLICY_ACT_DIM], float h_out[EEAC_POLICY_H_DIM])".to_owned()
    } else {
        "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], float duty[EEAC_POLICY_ACT_DIM])".to_owned()
    };
    let _ = write!(c, "{signature}\n{{\n{body}}}\n");
    if let Some(st) = &st {
        let counter =
            model.obs.error_integral || model.obs.previous_action || model.gru.is_some() || model.residual.is_some();
        let _ = write!(
            c,
            "\nvoid eeac_policy_reset(eeac_policy_state *state)\n{{\n{}{}}}\n\nvoid eeac_policy_step(eeac_policy_state *state, const float base_obs[EEAC_POLICY_BASE_OBS_DIM],\n                      {}float duty[EEAC_POLICY_ACT_DIM])\n{{\n{}}}\n",
            if counter { "    int k;\n" } else { "" },
            st.reset,
            step_inputs(model),
            st.step
        );
    }
    CFiles { header: h, source: c }
}

/// The inputs `eeac_policy_step` takes between `base_obs` and `duty`,
/// each with its comma: the gyro's rate for a policy that reads it, and a
/// residual PID's target rate.
fn step_inputs(model: &PolicyModel) -> String {
    let rate = if model.obs.measured_rate { "const float rate[3], " } else { "" };
    let target = if model.residual.is_some() { "const double target[3], " } else { "" };
    format!("{rate}{target}")
}

/// The header comment's words on `rate`, for a policy that reads it.
fn rate_comment(model: &PolicyModel) -> &'static str {
    if model.obs.measured_rate {
        ",\n   rate the gyro's body rate the error is taken from (rad/s, roll, pitch, yaw)"
    } else {
        ""
    }
}

/// `eeac_policy`'s signature for a residual policy, with its comment when
/// `declaration` (the header's), without a semicolon.
fn residual_signature(model: &PolicyModel, declaration: bool) -> String {
    let recurrent = model.gru.is_some();
    let signature = if recurrent {
        "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const float h_in[EEAC_POLICY_H_DIM],\n                 \
         const double target[3], const double pid_in[EEAC_POLICY_PID_DIM], float duty[EEAC_POLICY_ACT_DIM],\n                 \
         float h_out[EEAC_POLICY_H_DIM], double pid_out[EEAC_POLICY_PID_DIM])"
    } else {
        "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const double target[3],\n                 \
         const double pid_in[EEAC_POLICY_PID_DIM], float duty[EEAC_POLICY_ACT_DIM],\n                 \
         double pid_out[EEAC_POLICY_PID_DIM])"
    };
    if !declaration {
        return signature.to_owned();
    }
    let state = if recurrent {
        "and the states h_in and\n   \
         pid_in, and the states h_out and pid_out the next period passes as its h_in and pid_in. h_in and\n   \
         pid_in are all zeros at the first period of an episode; h_out may be h_in and pid_out pid_in (the\n   \
         states are then advanced in place). Reentrant, no allocation."
    } else {
        "and the PID's state pid_in,\n   \
         and the state pid_out the next period passes as its pid_in. pid_in is all zeros at the first period\n   \
         of an episode; pid_out may be pid_in (the state is then advanced in place). Reentrant, no allocation."
    };
    format!(
        "/* One control period of the residual policy: the deterministic duty of the four motors, each in [0, 1],\n   \
         the PID's duty plus the network's output, for the raw observation obs (layout above), the target rate\n   \
         in force target (rad/s, roll, pitch, yaw; obs[0:3] is target - gyro) {state} */\n{signature}"
    )
}

/// The residual PID's constants and the static functions `pid_extent` and
/// `residual_pid`, [`PidController::update`](eeac_common::pid::PidController::update)
/// in C: every operation of `common/src/pid.rs` in `double`, in its order.
fn residual_pid(pid: &ResidualPid) -> String {
    let g = &pid.gains;
    let mixer: Vec<String> =
        eeac_common::pid::MIXER.iter().map(|row| format!("    {{{}}}", row.map(literal_f64).join(", "))).collect();
    let mut c = String::new();
    let _ = write!(
        c,
        "/* The residual PID (common/src/pid.rs), in double as eeac steps it: P, I and D per axis (roll, pitch, yaw)\n   \
         on rates in deg/s. */\n{}\n{}\n{}\n\
         /* Bound of each axis' integral of the error, deg: integral_limit / (I * output_scale); HUGE_VAL (no clamp)\n   \
         on an axis with no I. */\n{}\n",
        axes_f64("PID_KP", pid.gain(0)),
        axes_f64("PID_KI", pid.gain(1)),
        axes_f64("PID_KD", pid.gain(2)),
        axes_f64("PID_INTEGRAL_BOUND_DEG", pid.integral_bound_deg()),
    );
    if let Some(limit) = g.command_limit {
        let _ = write!(
            c,
            "/* Each axis' command limit before the mixer, duty (Betaflight's pidsum_limit). */\n{}\n",
            axes_f64("PID_COMMAND_LIMIT", limit)
        );
    }
    let _ = write!(
        c,
        "/* The mixer: duty change of each motor (1 front-left, 2 front-right, 3 rear-right, 4 rear-left) per unit\n   \
         command on roll, pitch and yaw. */\nstatic const double PID_MIXER[4][3] = {{\n{}\n}};\n\
         /* Duty per unit of PID output, the base duty the mixer works around, and degrees per radian (180 / pi in\n   \
         double, as eeac converts). */\nstatic const double PID_OUTPUT_SCALE = {};\nstatic const double PID_THROTTLE = {};\n\
         static const double PID_DEG_PER_RAD = {};\n\n",
        mixer.join(",\n"),
        literal_f64(g.output_scale),
        literal_f64(g.throttle),
        literal_f64(ResidualPid::DEG_PER_RAD),
    );
    c.push_str(PID_EXTENT);
    let limit = if g.command_limit.is_some() { PID_LIMIT } else { "" };
    let _ = write!(c, "{PID_HEAD}{limit}{PID_MIX}");
    c
}

/// `pid_extent`: the smallest and the largest of four values, as `pid::mix`
/// folds them.
const PID_EXTENT: &str = "/* The smallest and the largest of four motors' values. */
static void pid_extent(const double v[4], double *lo, double *hi)
{
    int i;
    *lo = v[0];
    *hi = v[0];
    for (i = 1; i < 4; ++i) {
        if (v[i] < *lo) {
            *lo = v[i];
        }
        if (v[i] > *hi) {
            *hi = v[i];
        }
    }
}

";

/// `residual_pid` up to the axis commands.
const PID_HEAD: &str =
    "/* One step of the residual PID (PidController::update in common/src/pid.rs): its duty of the four motors,
   rounded to float, for the rate error error_rad_s (obs[0:3]) and the target rate in force, and its next state
   (layout above); pid_in is read in full before pid_out is written, so they may be the same array. */
static void residual_pid(const float error_rad_s[3], const double target[3], const double pid_in[EEAC_POLICY_PID_DIM],
                         float duty[EEAC_POLICY_ACT_DIM], double pid_out[EEAC_POLICY_PID_DIM])
{
    double e[3], measured[3], integral[3], axis[3];
    double rp[4], delta[4], trial[4];
    double error, rate_of_change, lo, hi, shift, spread, ok, too_much, k, d;
    int saturated = 0;
    int a, i, r;

    /* Per axis: the error and the measured rate target - error in deg/s, the measured rate's derivative (none at
       an episode's first step), the integral clamped to its bound, and the command. */
    for (a = 0; a < 3; ++a) {
        error = (double)error_rad_s[a];
        e[a] = error * PID_DEG_PER_RAD;
        measured[a] = (target[a] - error) * PID_DEG_PER_RAD;
        rate_of_change = pid_in[6] != 0.0 ? (measured[a] - pid_in[3 + a]) / EEAC_POLICY_DT_S : 0.0;
        integral[a] = pid_in[a] + e[a] * EEAC_POLICY_DT_S;
        if (integral[a] < -PID_INTEGRAL_BOUND_DEG[a]) {
            integral[a] = -PID_INTEGRAL_BOUND_DEG[a];
        }
        if (integral[a] > PID_INTEGRAL_BOUND_DEG[a]) {
            integral[a] = PID_INTEGRAL_BOUND_DEG[a];
        }
        axis[a] = (PID_KP[a] * e[a] + PID_KI[a] * integral[a] - PID_KD[a] * rate_of_change) * PID_OUTPUT_SCALE;
    }
";

/// `residual_pid`'s command limit.
const PID_LIMIT: &str = "    /* The command limit: a step with an axis cut to it counts as saturated. */
    for (a = 0; a < 3; ++a) {
        if (axis[a] > PID_COMMAND_LIMIT[a]) {
            axis[a] = PID_COMMAND_LIMIT[a];
            saturated = 1;
        } else if (axis[a] < -PID_COMMAND_LIMIT[a]) {
            axis[a] = -PID_COMMAND_LIMIT[a];
            saturated = 1;
        }
    }
";

/// `residual_pid` from the mixer on.
const PID_MIX: &str = "    /* The mixer (pid::mix): roll and pitch, then yaw. */
    for (i = 0; i < 4; ++i) {
        rp[i] = PID_MIXER[i][0] * axis[0] + PID_MIXER[i][1] * axis[1];
        delta[i] = rp[i] + PID_MIXER[i][2] * axis[2];
    }
    pid_extent(delta, &lo, &hi);
    if (hi - lo > 1.0) {
        /* More than the duty range: roll and pitch scaled down together if they alone span it, and yaw dropped;
           otherwise yaw scaled down, by bisection, until the spread fits. */
        saturated = 1;
        pid_extent(rp, &lo, &hi);
        spread = hi - lo;
        if (spread >= 1.0) {
            k = 1.0 / spread;
            for (i = 0; i < 4; ++i) {
                delta[i] = k * rp[i];
            }
        } else {
            ok = 0.0;
            too_much = 1.0;
            for (r = 0; r < 40; ++r) {
                k = 0.5 * (ok + too_much);
                for (i = 0; i < 4; ++i) {
                    trial[i] = rp[i] + k * PID_MIXER[i][2] * axis[2];
                }
                pid_extent(trial, &lo, &hi);
                if (hi - lo <= 1.0) {
                    ok = k;
                } else {
                    too_much = k;
                }
            }
            for (i = 0; i < 4; ++i) {
                delta[i] = rp[i] + ok * PID_MIXER[i][2] * axis[2];
            }
        }
        pid_extent(delta, &lo, &hi);
    }
    /* The whole set shifted into [0, 1], moving the throttle as little as possible. */
    if (PID_THROTTLE + lo < 0.0) {
        shift = -(PID_THROTTLE + lo);
    } else if (PID_THROTTLE + hi > 1.0) {
        shift = 1.0 - (PID_THROTTLE + hi);
    } else {
        shift = 0.0;
    }
    if (shift != 0.0) {
        saturated = 1;
    }
    for (i = 0; i < 4; ++i) {
        d = PID_THROTTLE + shift + delta[i];
        duty[i] = (float)(d < 0.0 ? 0.0 : (d > 1.0 ? 1.0 : d));
    }
    /* Conditional integration: on a saturated step an integrator keeps its value where the new one would be
       larger in magnitude. Then the measured rate, for the next step's derivative. */
    for (a = 0; a < 3; ++a) {
        d = integral[a] < 0.0 ? -integral[a] : integral[a];
        pid_out[a] = saturated && d > (pid_in[a] < 0.0 ? -pid_in[a] : pid_in[a]) ? pid_in[a] : integral[a];
    }
    for (a = 0; a < 3; ++a) {
        pid_out[3 + a] = measured[a];
    }
    pid_out[6] = 1.0;
}

";

/// A `static const float NAME[rows][cols]` definition of the row-major
/// `values`.
fn matrix(name: &str, values: &[f32], rows: usize, cols: usize) -> String {
    let body: Vec<String> =
        values.chunks(cols).map(|row| format!("    {{\n{}\n    }}", initialiser(row, 4, "        "))).collect();
    format!("static const float {name}[{rows}][{cols}] = {{\n{}\n}};", body.join(",\n"))
}

/// A `static const float NAME[n]` definition of `values`.
fn vector(name: &str, values: &[f32]) -> String {
    format!("static const float {name}[{}] = {{\n{}\n}};", values.len(), initialiser(values, 4, "    "))
}

/// The GRU step of `eeac_policy`'s body: from the normalised input `x`
/// (`dim` values) and `h_in` to the new state `gru_h` (`hidden` values),
/// copied to `h_out`, in the operations and order of
/// `common/src/nn/gru.rs`.
fn gru_step(hidden: usize, dim: usize) -> String {
    let (h, g3) = (hidden, 3 * hidden);
    format!(
        "    /* GRU: the input and recurrent projections, each sum started at its bias. */\n\
         \x20   for (j = 0; j < {g3}; ++j) {{\n        float acc = GRU_B_IH[j];\n        for (i = 0; i < {dim}; ++i) {{\n            acc += GRU_W_IH[j][i] * x[i];\n        }}\n        gi[j] = acc;\n    }}\n\
         \x20   for (j = 0; j < {g3}; ++j) {{\n        float acc = GRU_B_HH[j];\n        for (i = 0; i < {h}; ++i) {{\n            acc += GRU_W_HH[j][i] * h_in[i];\n        }}\n        gh[j] = acc;\n    }}\n\
         \x20   /* The reset and update gates, the candidate state, and the new state (1 - z) n + z h. */\n\
         \x20   for (j = 0; j < {h}; ++j) {{\n\
         \x20       float r = 1.0f / (1.0f + expf(-(gi[j] + gh[j])));\n\
         \x20       float z = 1.0f / (1.0f + expf(-(gi[{h} + j] + gh[{h} + j])));\n\
         \x20       float n = tanhf(gi[{two_h} + j] + r * gh[{two_h} + j]);\n\
         \x20       gru_h[j] = (1.0f - z) * n + z * h_in[j];\n\
         \x20   }}\n\
         \x20   /* h_in is read in full before h_out is written: they may be the same array. */\n\
         \x20   for (j = 0; j < {h}; ++j) {{\n        h_out[j] = gru_h[j];\n    }}\n",
        two_h = 2 * h
    )
}

#[cfg(test)]
mod tests {
    use eeac_common::observation::ObsConfig;
    use sha2::{Digest, Sha256};

    use super::super::model::Norm;
    use super::super::model::tests::{best_pid, gru_model, model, residual_model};
    use super::*;

    /// `m` observing every extension the C step function builds (the
    /// integral with a band, the previous duty, two past frames: 28 inputs).
    fn extended(mut m: PolicyModel) -> PolicyModel {
        m.obs = ObsConfig {
            error_integral: true,
            integral_band_rad_s: Some(1.0),
            previous_action: true,
            history: 2,
            ..Default::default()
        };
        let dim = m.obs.dim();
        let weights = |rows: usize| -> Vec<f32> { (0..rows * dim).map(|k| (k % 13) as f32 * 0.05 - 0.3).collect() };
        match m.gru.as_mut() {
            Some(g) => {
                g.w_ih = weights(3 * g.hidden);
                g.n_in = dim;
            }
            None => {
                let first = &mut m.layers[0];
                first.weight = weights(first.n_out);
                first.n_in = dim;
            }
        }
        m.norm = m.norm.map(|_| Norm { mean: vec![0.1; dim], inv_std: vec![2.0; dim], clip: 10.0 });
        m
    }

    #[test]
    fn literals_read_back_exactly() {
        for v in [0.1f32, -1.0e-30, 3.402_823_5e38, 1.0 / 3.0, f32::MIN_POSITIVE, 0.0, -0.0] {
            let lit = literal(v);
            let back: f32 = lit.trim_end_matches('f').parse().expect("a number");
            assert_eq!(back.to_bits(), v.to_bits(), "{lit}");
        }
    }

    #[test]
    fn the_source_holds_every_weight_and_the_preamble_the_sizes() {
        let m = model(true, true);
        let files = generate(&m, "eeac_policy.h");
        assert!(files.source.contains("#include \"eeac_policy.h\""));
        assert!(files.header.contains("#define EEAC_POLICY_OBS_DIM 7"));
        assert!(files.header.contains("void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM]"));
        assert!(!files.header.contains("eeac_policy_state"), "no state without extensions");
        for w in &m.layers[1].weight {
            assert!(files.source.contains(&literal(*w)), "{w}");
        }
        // 1444 parameters and 14 normaliser values, 4 bytes each.
        assert!(files.source.contains("Flash: 5832 bytes"), "{}", &files.source[..1500]);
        assert!(files.source.contains("2774 floating-point operations"));
        assert!(files.source.contains("expf"));
        let linear = generate(&model(false, false), "p.h");
        assert!(!linear.source.contains("expf") && !linear.source.contains("OBS_MEAN"));
    }

    #[test]
    fn feed_forward_files_keep_their_text() {
        // SHA-256 of header, a zero byte and source: a change to the
        // writer that alters a feed-forward policy's files shows here.
        for (m, want) in [
            (model(true, true), "ab1fcd520a50fe9089002d8dbd4b37e32df73ce2b5af7218398ba0ef7b196444"),
            (model(false, false), "d61e99a84e5b1099b674b69a2cadd09efb55689d1d13ed552aa9d787988ce456"),
            (extended(model(true, true)), "656f4c135d9dd54048c8fcf206096fa1ad5c9e7fb805298ece956a2faddd2fa2"),
        ] {
            let files = generate(&m, "eeac_policy.h");
            let mut hasher = Sha256::new();
            hasher.update(files.header.as_bytes());
            hasher.update([0]);
            hasher.update(files.source.as_bytes());
            let digest: String = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
            assert_eq!(digest, want, "{}", m.obs_dim());
        }
    }

    #[test]
    fn a_recurrent_policy_takes_its_state_and_owns_one_in_the_step_function() {
        let m = gru_model(8, true);
        let files = generate(&m, "eeac_policy.h");
        let (h, c) = (&files.header, &files.source);
        assert!(h.contains("#define EEAC_POLICY_H_DIM 8") && h.contains("#define EEAC_POLICY_BASE_OBS_DIM 7"), "{h}");
        assert!(
            h.contains(
                "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const float h_in[EEAC_POLICY_H_DIM],\n                 \
                 float duty[EEAC_POLICY_ACT_DIM], float h_out[EEAC_POLICY_H_DIM]);"
            ),
            "{h}"
        );
        assert!(h.contains("h_in is all zeros at the first period of an episode"), "{h}");
        assert!(h.contains("    float h[EEAC_POLICY_H_DIM];\n} eeac_policy_state;"), "{h}");
        assert!(!h.contains("int started;"), "no observation state without extensions");
        assert!(c.contains("static const float GRU_W_IH[24][7]") && c.contains("static const float GRU_W_HH[24][8]"));
        let g = m.gru.as_ref().expect("recurrent");
        for w in g.w_ih.iter().chain(&g.w_hh).chain(&g.b_ih).chain(&g.b_hh) {
            assert!(c.contains(&literal(*w)), "{w}");
        }
        assert!(c.contains("static const float FC0_WEIGHT[32][8]") && !c.contains("FC2_WEIGHT"));
        // The MLP reads the new state, and the state may be updated in place.
        assert!(c.contains("acc += FC0_WEIGHT[j][i] * gru_h[i];") && c.contains("h_out[j] = gru_h[j];"));
        assert!(c.contains("float n = tanhf(gi[16 + j] + r * gh[16 + j]);"), "{c}");
        assert!(c.contains("state->h[k] = 0.0f;") && c.contains("eeac_policy(base_obs, state->h, duty, state->h);"));
        // 828 parameters and 14 normaliser values, 4 bytes each; the cost of
        // `flops_count_each_weight_twice`'s GRU twin.
        assert!(c.contains("Flash: 3368 bytes"), "{}", &c[..2500]);
        assert!(c.contains("1606 floating-point operations") && c.contains("40 calls of tanhf and 20 of expf"));
        assert!(c.contains("State layout:\n *   h_in[0:8], h_out[0:8]: the GRU's state"), "{}", &c[..2500]);
        assert!(c.contains("the caller keeps the recurrent state (32 bytes)"));

        // With the observation's extensions too, the step function keeps both.
        let files = generate(&extended(gru_model(8, true)), "eeac_policy.h");
        assert!(files.header.contains("int started;") && files.header.contains("float h[EEAC_POLICY_H_DIM];"));
        assert!(files.source.contains("eeac_policy(obs, state->h, duty, state->h);"));
        assert!(!files.source.contains("eeac_policy(obs, duty);"));
        assert!(files.source.contains("static const float GRU_W_IH[24][28]"));
    }

    #[test]
    fn a_residual_policy_carries_its_pid_and_its_state() {
        let pid = best_pid();
        let m = residual_model(pid.clone());
        let files = generate(&m, "eeac_policy.h");
        let (h, c) = (&files.header, &files.source);
        assert!(h.contains("#define EEAC_POLICY_PID_DIM 7") && h.contains("#define EEAC_POLICY_DT_S 0.001"), "{h}");
        assert!(
            h.contains(
                "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const double target[3],\n                 \
                 const double pid_in[EEAC_POLICY_PID_DIM], float duty[EEAC_POLICY_ACT_DIM],\n                 \
                 double pid_out[EEAC_POLICY_PID_DIM]);"
            ),
            "{h}"
        );
        assert!(h.contains("pid_in is all zeros at the first period\n   of an episode"), "{h}");
        // Without extensions or a GRU, the state is the PID's alone.
        assert!(
            h.contains("    double pid[EEAC_POLICY_PID_DIM];\n} eeac_policy_state;") && !h.contains("int started;")
        );
        assert!(h.contains("const double target[3], float duty[EEAC_POLICY_ACT_DIM]);"), "{h}");
        assert!(c.contains("eeac_policy(base_obs, target, state->pid, duty, state->pid);"), "{c}");
        assert!(c.contains("state->pid[k] = 0.0;"));
        // The PID's constants, each reading back to the gains exactly.
        let g = &pid.gains;
        for (name, values) in [
            ("PID_KP", pid.gain(0)),
            ("PID_KI", pid.gain(1)),
            ("PID_KD", pid.gain(2)),
            ("PID_INTEGRAL_BOUND_DEG", pid.integral_bound_deg()),
            ("PID_COMMAND_LIMIT", g.command_limit.expect("best's PID is limited")),
        ] {
            let line = c.lines().find(|l| l.starts_with(&format!("static const double {name}[3] = {{"))).expect(name);
            let inner = line.split_once('{').and_then(|(_, r)| r.split_once('}')).expect("an initialiser").0;
            let back: Vec<f64> = inner.split(", ").map(|v| v.parse().expect("a number")).collect();
            assert_eq!(back, values, "{line}");
        }
        for (name, v) in [
            ("PID_OUTPUT_SCALE", g.output_scale),
            ("PID_THROTTLE", 0.300969),
            ("PID_DEG_PER_RAD", 180.0 / std::f64::consts::PI),
        ] {
            assert!(c.contains(&format!("static const double {name} = {};", literal_f64(v))), "{name}");
        }
        // The PID first, then the network's correction added in float and clipped.
        assert!(c.contains("    residual_pid(obs, target, pid_in, pid_duty, pid_out);\n"), "{c}");
        assert!(
            c.contains("acc = pid_duty[j] + acc;\n        duty[j] = acc < 0.0f ? 0.0f : (acc > 1.0f ? 1.0f : acc);")
        );
        assert!(c.contains("for (r = 0; r < 40; ++r) {") && c.contains("if (axis[a] > PID_COMMAND_LIMIT[a]) {"));
        // The preamble says what the PID is and costs.
        assert!(c.contains(" * Residual PID:\n *   PID 'efficient' on rates in deg/s"), "{}", &c[..4000]);
        assert!(c.contains("adds 240 bytes of double constants and 288 bytes of stack"), "{}", &c[..4000]);
        assert!(c.contains("costs 71 double-precision operations per call, 612 more"), "{}", &c[..4000]);
        assert!(c.contains("the caller keeps its state (56 bytes)"));

        // Without a command limit, no limit's code; an axis without I has
        // no clamp (HUGE_VAL).
        let mut free = pid.clone();
        free.gains.command_limit = None;
        free.gains.yaw[1] = 0.0;
        let files = generate(&residual_model(free), "eeac_policy.h");
        assert!(!files.source.contains("PID_COMMAND_LIMIT") && files.source.contains(", HUGE_VAL};"));
        assert!(files.source.contains("adds 216 bytes of double constants"));

        // Recurrent, with every extension the step function builds: all
        // three states, and eeac_policy takes and gives both of its own.
        let mut gru = extended(gru_model(8, true));
        gru.residual = Some(pid);
        let files = generate(&gru, "eeac_policy.h");
        let (h, c) = (&files.header, &files.source);
        assert!(h.contains(
            "void eeac_policy(const float obs[EEAC_POLICY_OBS_DIM], const float h_in[EEAC_POLICY_H_DIM],\n                 \
             const double target[3], const double pid_in[EEAC_POLICY_PID_DIM], float duty[EEAC_POLICY_ACT_DIM],\n                 \
             float h_out[EEAC_POLICY_H_DIM], double pid_out[EEAC_POLICY_PID_DIM]);"
        ));
        assert!(h.contains("int started;") && h.contains("float h[EEAC_POLICY_H_DIM];") && h.contains("double pid["));
        assert!(h.contains("its residual PID's state, its GRU's state and what its observation remembers"), "{h}");
        assert!(c.contains("eeac_policy(obs, state->h, target, state->pid, duty, state->h, state->pid);"), "{c}");
        assert!(c.contains("state->previous_duty[k] = duty[k];"));
    }
}
