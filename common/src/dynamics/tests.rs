//! Checks of docs/reference/simulator.md §7 on the physics, and the fast kernel against the
//! reference model.

use super::*;
use crate::seed;
use rand::RngExt;

fn kernel() -> RigKernel {
    RigKernel::new(&SimConfig::default())
}

fn torque(k: &RigKernel, w: [f64; 4]) -> [f64; 3] {
    k.rotor_torque(&w.map(|v| [v])).map(|v| v[0])
}

/// §7.1: equal rotor speeds give zero torque.
#[test]
fn equal_rotor_speeds_give_zero_torque() {
    let k = kernel();
    for w in [0.0, 300.0, 803.0, 1100.0] {
        let t = torque(&k, [w; 4]);
        for v in t {
            assert!(v.abs() < 1e-15, "{t:?} at {w}");
        }
        let mut omega = [0.0; 3];
        let mut rotor = [w; 4];
        for _ in 0..1000 {
            k.step(&mut omega, &mut rotor, &[w; 4]);
        }
        assert_eq!(omega, [0.0; 3]);
    }
}

/// §7.2: a motor step reaches 63.2 % after τ_up rising and τ_down falling.
#[test]
fn motor_step_reaches_63_percent_at_one_time_constant() {
    let sim = SimConfig { dt_s: 0.0005, ..SimConfig::default() };
    let k = RigKernel::new(&sim);
    let w_max = 1100.0;
    // Rising from stopped: τ_up = 12.5 ms = 25 steps of 0.5 ms.
    let (mut omega, mut rotor) = ([0.0; 3], [0.0; 4]);
    for _ in 0..25 {
        k.step(&mut omega, &mut rotor, &[w_max; 4]);
    }
    let rise = 1.0 - (-1.0f64).exp();
    assert!((rotor[0] / w_max - rise).abs() < 1e-12, "{}", rotor[0] / w_max);
    assert!((rise - 0.632).abs() < 1e-3);
    // Falling from full speed: τ_down = 25 ms = 50 steps.
    let mut rotor = [w_max; 4];
    for _ in 0..50 {
        k.step(&mut omega, &mut rotor, &[0.0; 4]);
    }
    assert!((1.0 - rotor[0] / w_max - rise).abs() < 1e-12, "{}", rotor[0] / w_max);
}

/// `implied_duty` inverts one kernel step: from the rotor speeds before and
/// after, it recovers the duty held over the step, rising and falling, at
/// the ends of the range and when the rotor does not move.
#[test]
fn implied_duty_recovers_the_duty_of_one_kernel_step() {
    let sim = SimConfig::default();
    let k = RigKernel::new(&sim);
    let a = &sim.airframe;
    let w_max = a.max_rotor_speed_rad_s;
    let mut rng = seed::rng(7, &[]);
    let mut cases: Vec<([f64; 4], [f64; 4])> = vec![
        ([0.0; 4], [0.0, 1.0, 0.5, 0.25]),
        ([w_max; 4], [0.0, 1.0, 0.999, 0.3]),
        ([0.4 * w_max; 4], [0.4, 0.4, 0.4, 0.4]),
    ];
    for _ in 0..200 {
        cases.push((std::array::from_fn(|_| rng.random::<f64>() * w_max), std::array::from_fn(|_| rng.random())));
    }
    for (before, duty) in cases {
        let (mut omega, mut rotor) = ([0.0; 3], before);
        k.step(&mut omega, &mut rotor, &duty.map(|u| u * w_max));
        for i in 0..4 {
            let got = implied_duty(a, before[i], rotor[i], sim.dt_s);
            assert!((got - duty[i]).abs() < 1e-9, "motor {i}: {before:?} -> {rotor:?} under {duty:?} gave {got}");
        }
    }
}

/// §7.3: the paper's six-row motor table gives the stated rate signs.
#[test]
fn paper_motor_table_gives_stated_rate_signs() {
    // (row, motors up (1-based), axis, sign of the rate after the step).
    let table: [(&str, [usize; 2], usize, f64); 6] = [
        ("pitch down", [3, 4], 1, -1.0),
        ("pitch up", [1, 2], 1, 1.0),
        ("roll left", [2, 3], 0, -1.0),
        ("roll right", [1, 4], 0, 1.0),
        ("yaw left", [2, 4], 2, -1.0),
        ("yaw right", [1, 3], 2, 1.0),
    ];
    let k = kernel();
    for (name, up, axis, sign) in table {
        let (base, delta) = (600.0, 100.0);
        let w: [f64; 4] = std::array::from_fn(|i| if up.contains(&(i + 1)) { base + delta } else { base - delta });
        let (mut omega, mut rotor) = ([0.0; 3], w);
        for _ in 0..10 {
            k.step(&mut omega, &mut rotor, &w);
        }
        assert_eq!(omega[axis].signum(), sign, "{name}: {omega:?}");
        // Iris's arms are not symmetric (0.22 m front, 0.20 m rear), so a
        // yaw command also rolls a little; the commanded axis still leads.
        for other in (0..3).filter(|a| *a != axis) {
            assert!(omega[other].abs() < 0.5 * omega[axis].abs(), "{name}: cross-coupling {omega:?}");
        }
    }
    // On a symmetric X frame the table's rows move only their own axis.
    let mut sim = SimConfig::default();
    sim.airframe.rotor_positions_m = [[0.15, -0.15], [0.15, 0.15], [-0.15, 0.15], [-0.15, -0.15]];
    let k = RigKernel::new(&sim);
    for (name, up, axis, sign) in table {
        let w: [f64; 4] = std::array::from_fn(|i| if up.contains(&(i + 1)) { 700.0 } else { 500.0 });
        let t = torque(&k, w);
        assert_eq!(t[axis].signum(), sign, "{name}: {t:?}");
        for other in (0..3).filter(|a| *a != axis) {
            assert!(t[other].abs() < 1e-15, "{name}: {t:?}");
        }
    }
}

/// §7.4: torque-free motion conserves ½ΩᵀJΩ and |JΩ| to < 1e-9 over 60 s.
#[test]
fn torque_free_motion_conserves_energy_and_momentum() {
    for inertia in [[0.029125, 0.029125, 0.055225], [0.02, 0.035, 0.05]] {
        let mut sim = SimConfig::default();
        sim.airframe.inertia_kg_m2 = inertia;
        let k = RigKernel::new(&sim);
        // Spin mostly about the intermediate axis: the hardest case.
        let mut omega = [0.3, 6.0, 0.2];
        let mut rotor = [0.0; 4];
        let e0 = rotational_energy_j(&inertia, &omega);
        let l0 = angular_momentum_norm(&inertia, &omega);
        for _ in 0..60_000 {
            k.step(&mut omega, &mut rotor, &[0.0; 4]);
        }
        let e = rotational_energy_j(&inertia, &omega);
        let l = angular_momentum_norm(&inertia, &omega);
        assert!(((e - e0) / e0).abs() < 1e-9, "energy drift {}", (e - e0) / e0);
        assert!(((l - l0) / l0).abs() < 1e-9, "momentum drift {}", (l - l0) / l0);
    }
}

/// Body rates after `t_end` seconds of a fixed rotor reference from rest.
fn rates_after(dt: f64, t_end: f64) -> [f64; 3] {
    let sim = SimConfig { dt_s: dt, ..SimConfig::default() };
    let k = RigKernel::new(&sim);
    let w_ref = [1100.0, 200.0, 800.0, 100.0];
    let (mut omega, mut rotor) = ([0.0; 3], [0.0; 4]);
    for _ in 0..(t_end / dt).round() as usize {
        k.step(&mut omega, &mut rotor, &w_ref);
    }
    omega
}

/// §7.5: the RK4 error falls ~16× when the step halves.
#[test]
fn rk4_error_falls_sixteen_fold_when_dt_halves() {
    let t = 0.256;
    let reference = rates_after(0.001 / 64.0, t);
    let err = |dt: f64| {
        let o = rates_after(dt, t);
        (0..3).map(|a| (o[a] - reference[a]).powi(2)).sum::<f64>().sqrt()
    };
    let (e1, e2, e4) = (err(0.004), err(0.002), err(0.001));
    for ratio in [e1 / e2, e2 / e4] {
        assert!((12.0..20.0).contains(&ratio), "ratios {} {} (errors {e1} {e2} {e4})", e1 / e2, e2 / e4);
    }
}

fn random_rig_case(rng: &mut crate::seed::Rng) -> ([f64; 3], [f64; 4], [f64; 4]) {
    let omega = std::array::from_fn(|_| rng.random_range(-10.0..10.0));
    let rotor = std::array::from_fn(|_| rng.random_range(0.0..1100.0));
    let rotor_ref = std::array::from_fn(|_| rng.random_range(0.0..1100.0));
    (omega, rotor, rotor_ref)
}

/// The fast kernel and the nalgebra reference model agree (they share the
/// equations, not the code).
#[test]
fn kernel_matches_reference_model() {
    for reaction in [false, true] {
        let sim = SimConfig { rotor_inertia_reaction: reaction, ..SimConfig::default() };
        let k = RigKernel::new(&sim);
        let model = RigidBodyModel::new(&sim);
        let mut rng = seed::rng(42, &[]);
        for _ in 0..200 {
            let (omega0, rotor0, rotor_ref) = random_rig_case(&mut rng);
            let (mut omega, mut rotor) = (omega0, rotor0);
            k.step(&mut omega, &mut rotor, &rotor_ref);
            let mut s = RigidBodyState::at_rest(0.0);
            s.omega_rad_s = Vector3::from(omega0);
            s.rotor_rad_s = rotor0;
            model.step(&mut s, &rotor_ref, sim.dt_s);
            for a in 0..3 {
                assert!((omega[a] - s.omega_rad_s[a]).abs() < 1e-12 * (1.0 + omega[a].abs()), "{omega:?} {s:?}");
            }
            for i in 0..4 {
                assert!((rotor[i] - s.rotor_rad_s[i]).abs() < 1e-9, "{rotor:?} {s:?}");
            }
        }
    }
}

/// Lanes of the blocked kernel give exactly the one-quadcopter results.
#[test]
fn kernel_lanes_are_bit_identical_to_scalar_steps() {
    let k = kernel();
    let mut rng = seed::rng(9, &[]);
    let cases: Vec<_> = (0..4).map(|_| random_rig_case(&mut rng)).collect();
    let mut omega: [[f64; 4]; 3] = std::array::from_fn(|a| std::array::from_fn(|l| cases[l].0[a]));
    let mut rotor: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|l| cases[l].1[i]));
    let rotor_ref: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|l| cases[l].2[i]));
    k.step_lanes::<4>(&mut omega, &mut rotor, &rotor_ref);
    for (l, (o0, w0, r)) in cases.iter().enumerate() {
        let (mut o, mut w) = (*o0, *w0);
        k.step(&mut o, &mut w, r);
        for a in 0..3 {
            assert_eq!(o[a].to_bits(), omega[a][l].to_bits());
        }
        for i in 0..4 {
            assert_eq!(w[i].to_bits(), rotor[i][l].to_bits());
        }
    }
}

/// The rotor-inertia reaction: spinning rotors up with a net spin gives a yaw
/// kick opposite to the net rotor acceleration.
#[test]
fn rotor_inertia_reaction_kicks_yaw() {
    let mut sim = SimConfig { rotor_inertia_reaction: true, ..SimConfig::default() };
    sim.airframe.moment_constant_m = 0.0;
    let k = RigKernel::new(&sim);
    // Only motor 1 (ccw, spin vector −z) accelerates: its momentum grows
    // along −z, so the body reacts along +z.
    let (mut omega, mut rotor) = ([0.0; 3], [0.0; 4]);
    k.step(&mut omega, &mut rotor, &[1100.0, 0.0, 0.0, 0.0]);
    let j_r = sim.airframe.rotor_inertia_kg_m2;
    let expected = j_r * rotor[0] / sim.airframe.inertia_kg_m2[2];
    assert!(omega[2] > 0.0);
    // Angular momentum balance about z: J_z Ω_z = J_r Δω (torque-free in z).
    assert!((omega[2] - expected).abs() < 1e-7 * expected, "{} vs {expected}", omega[2]);
}

/// Free mode: with the rotors stopped the body falls as ½ g t².
#[test]
fn free_fall_matches_closed_form() {
    let sim = SimConfig { mode: SimMode::Free, ..SimConfig::default() };
    let model = RigidBodyModel::new(&sim);
    let mut s = RigidBodyState::at_rest(0.0);
    for _ in 0..1000 {
        model.step(&mut s, &[0.0; 4], 0.001);
    }
    let z = 0.5 * STANDARD_GRAVITY_M_S2 * 1.0;
    assert!((s.position_m.z - z).abs() < 1e-9, "{}", s.position_m.z);
    assert!((s.velocity_m_s.z - STANDARD_GRAVITY_M_S2).abs() < 1e-9);
}

/// Free mode: at the hover rotor speed the body stays put; rotor drag slows
/// horizontal motion.
#[test]
fn free_mode_hovers_and_drag_decelerates() {
    let sim = SimConfig { mode: SimMode::Free, ..SimConfig::default() };
    let model = RigidBodyModel::new(&sim);
    let hover = sim.airframe.hover_rotor_speed_rad_s(sim.gravity_m_s2);
    let mut s = RigidBodyState::at_rest(hover);
    for _ in 0..1000 {
        model.step(&mut s, &[hover; 4], 0.001);
    }
    assert!(s.position_m.norm() < 1e-9, "{:?}", s.position_m);
    let mut s = RigidBodyState::at_rest(hover);
    s.velocity_m_s = Vector3::new(2.0, 0.0, 0.0);
    for _ in 0..1000 {
        model.step(&mut s, &[hover; 4], 0.001);
    }
    let decel_rate = 4.0 * hover * sim.airframe.rotor_drag_coefficient / sim.airframe.mass_kg;
    let expected = 2.0 * (-decel_rate * 1.0f64).exp();
    assert!((s.velocity_m_s.x - expected).abs() < 1e-6, "{} vs {expected}", s.velocity_m_s.x);
}

/// Attitude integration: a constant yaw rate turns the quaternion by the
/// closed-form angle.
#[test]
fn attitude_follows_constant_rate() {
    let mut q = [1.0, 0.0, 0.0, 0.0];
    for _ in 0..1000 {
        rotate_attitude(&mut q, [0.0, 0.0, 1.5], 0.001);
    }
    let half = 0.75f64;
    assert!((q[0] - half.cos()).abs() < 1e-12 && (q[3] - half.sin()).abs() < 1e-12, "{q:?}");
    // And the reference model's quaternion agrees for a rig spin.
    let sim = SimConfig::default();
    let model = RigidBodyModel::new(&sim);
    let mut s = RigidBodyState::at_rest(0.0);
    s.omega_rad_s = Vector3::new(0.0, 0.0, 1.5);
    for _ in 0..1000 {
        model.step(&mut s, &[0.0; 4], 0.001);
    }
    let qr = s.attitude.quaternion();
    assert!((qr.w - half.cos()).abs() < 1e-9 && (qr.k - half.sin()).abs() < 1e-9, "{qr:?}");
}
