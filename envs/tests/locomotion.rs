//! Physics and task checks of the locomotion bodies against analytic motion and the Gymnasium
//! task definitions.

use qtbench_envs::locomotion::{self, LocomotionEnv, LOCOMOTION_IDS};
use qtbench_envs::{make, make_locomotion, Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn env(id: &str) -> LocomotionEnv {
    make_locomotion(id).unwrap()
}

#[test]
fn masses_match_the_mujoco_models() {
    // Capsule volumes × 1000 kg/m³ (hopper, walker2d) and `settotalmass` (cheetah).
    for (id, mass) in [
        ("hopper-like-v0", 15.82),
        ("walker2d-like-v0", 23.68),
        ("halfcheetah-like-v0", 14.0),
    ] {
        let got = env(id).body().total_mass();
        // Each hinge adds its armature as inertia only, never as mass.
        assert!((got - mass).abs() < 0.01, "{id}: {got} kg");
    }
}

#[test]
fn a_body_in_the_air_falls_freely() {
    // Lifted 3 m with zero velocity and no torque the whole body falls as one rigid piece:
    // z(t) = z0 − g t²/2, x, pitch and joints unchanged.
    for id in LOCOMOTION_IDS {
        let mut env = env(id);
        let mut qpos = env.initial_qpos();
        qpos[1] += 3.0;
        let n = qpos.len();
        env.set_mujoco_state(&qpos, &vec![0.0; n]);
        let dt = env.task().control_period;
        let steps = (0.5 / dt).round() as usize; // 0.5 s: falls 1.23 m, still airborne
        for _ in 0..steps {
            env.body_mut().advance(&vec![0.0; n - 3]);
        }
        let (q, v) = env.mujoco_state();
        let t = steps as f32 * dt;
        let expected_z = qpos[1] - 0.5 * 9.81 * t * t;
        // rapier integrates semi-implicitly: z lags the analytic parabola by g·t·dt/2 at most.
        let tolerance = 9.81 * t * dt;
        assert!(
            (q[1] - expected_z).abs() < tolerance,
            "{id}: z {} vs {expected_z}",
            q[1]
        );
        assert!((v[1] + 9.81 * t).abs() < 1e-3, "{id}: vz {}", v[1]);
        assert!(
            q[0].abs() < 1e-4 && q[2].abs() < 1e-4,
            "{id}: drifted {q:?}"
        );
        for (j, angle) in q[3..].iter().enumerate() {
            assert!(angle.abs() < 1e-3, "{id}: joint {j} moved to {angle}");
        }
    }
}

#[test]
fn set_state_and_state_round_trip() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for id in LOCOMOTION_IDS {
        let mut env = env(id);
        let ranges: Vec<[f32; 2]> = env.task().morphology.hinges().map(|h| h.range).collect();
        let mut qpos = env.initial_qpos();
        qpos[0] = 0.7;
        qpos[1] += 0.4;
        qpos[2] = 0.3;
        for (q, r) in qpos[3..].iter_mut().zip(&ranges) {
            *q = rng.random_range(r[0]..r[1]);
        }
        let qvel: Vec<f32> = (0..qpos.len())
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        env.set_mujoco_state(&qpos, &qvel);
        let (q, v) = env.mujoco_state();
        for i in 0..qpos.len() {
            assert!(
                (q[i] - qpos[i]).abs() < 1e-4,
                "{id} qpos[{i}]: {} vs {}",
                q[i],
                qpos[i]
            );
            assert!(
                (v[i] - qvel[i]).abs() < 1e-4,
                "{id} qvel[{i}]: {} vs {}",
                v[i],
                qvel[i]
            );
        }
    }
}

#[test]
fn a_body_at_rest_on_the_ground_stays_at_rest() {
    // Zero action: the hopper and walker topple (an inverted pendulum), the cheetah sits down;
    // once settled, 1000 more control steps must neither move nor sink the body.
    for id in LOCOMOTION_IDS {
        let mut env = env(id);
        env.reset(Some(0));
        let n = env.action_space().dim();
        for _ in 0..1000 {
            env.body_mut().advance(&vec![0.0; n]);
        }
        let (settled, _) = env.mujoco_state();
        let mut lowest = f32::INFINITY;
        for _ in 0..1000 {
            env.body_mut().advance(&vec![0.0; n]);
            lowest = lowest.min(env.body().min_clearance());
        }
        let (q, v) = env.mujoco_state();
        assert!(q.iter().chain(&v).all(|x| x.is_finite()), "{id}");
        let drift = ((q[0] - settled[0]).powi(2) + (q[1] - settled[1]).powi(2)).sqrt();
        assert!(drift < 0.01, "{id}: drifted {drift} m in 1000 steps");
        for i in 2..q.len() {
            assert!(
                (q[i] - settled[i]).abs() < 0.01,
                "{id}: coordinate {i} moved"
            );
        }
        // Measured: drift 0.1 / 0.0 / 8 mm (hopper / cheetah / walker), resting contacts within
        // rapier's allowed linear error (≤ 0.6 mm).
        assert!(lowest > -0.005, "{id}: sank {lowest} m into the floor");
    }
}

#[test]
fn random_actions_keep_bodies_finite_above_ground_and_within_limits() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for id in LOCOMOTION_IDS {
        let mut env = env(id);
        let ranges: Vec<[f32; 2]> = env.task().morphology.hinges().map(|h| h.range).collect();
        let n = env.action_space().dim();
        let (mut steps, mut episodes) = (0, 0);
        let (mut lowest, mut overshoot, mut off_plane) = (f32::INFINITY, 0.0f32, 0.0f32);
        env.reset(Some(5));
        while steps < 20_000 {
            // Bang-bang actions stress the joints and contacts more than uniform ones.
            let action: Vec<f32> = (0..n)
                .map(|_| {
                    if rng.random_bool(0.5) {
                        1.0
                    } else {
                        rng.random_range(-1.0..1.0)
                    }
                })
                .collect();
            let step = env.step(&action).unwrap();
            steps += 1;
            assert!(
                step.observation.iter().all(|x| x.is_finite()),
                "{id}: {step:?}"
            );
            assert!(step.reward.is_finite());
            let (q, _) = env.mujoco_state();
            for (angle, r) in q[3..].iter().zip(&ranges) {
                overshoot = overshoot.max(r[0] - angle).max(angle - r[1]);
            }
            lowest = lowest.min(env.body().min_clearance());
            off_plane = off_plane.max(env.body().max_off_plane());
            if step.terminated || step.truncated {
                env.reset(None);
                episodes += 1;
            }
        }
        // Measured with these seeds (hopper / cheetah / walker): floor penetration 0.7 / 25 /
        // 2 mm (the cheetah flipping onto its head), joint-limit overshoot 0.07 / 0.10 / 0.17
        // rad (rapier enforces a limit only once it is violated; MuJoCo's limits are soft too),
        // off-plane 0.0 / 6.4 / 0.0 mm.
        assert!(lowest > -0.035, "{id}: {lowest} m below the floor");
        assert!(
            overshoot < 0.2,
            "{id}: joint limit exceeded by {overshoot} rad"
        );
        assert!(
            off_plane < 0.01,
            "{id}: left the sagittal plane by {off_plane} m"
        );
        assert!(episodes > 0, "{id}");
    }
}

#[test]
fn observations_follow_the_gymnasium_layout() {
    for id in LOCOMOTION_IDS {
        let mut env = env(id);
        let obs = env.reset(Some(1));
        let (q, v) = env.mujoco_state();
        assert_eq!(obs.len(), env.observation_dim());
        assert_eq!(obs.len(), q.len() - 1 + v.len());
        assert_eq!(
            &obs[..q.len() - 1],
            &q[1..],
            "{id}: positions without root x"
        );
        let clip = env.task().velocity_clip.unwrap_or(f32::INFINITY);
        for (o, v) in obs[q.len() - 1..].iter().zip(&v) {
            assert_eq!(*o, v.clamp(-clip, clip));
        }
    }
    // Heights as in MuJoCo: absolute for the hopper (rootz ref 1.25), displacement for the cheetah.
    let obs = env("hopper-like-v0").reset(Some(0));
    assert!((obs[0] - 1.25).abs() < 0.01);
    let obs = env("halfcheetah-like-v0").reset(Some(0));
    assert!(obs[0].abs() < 0.11);
}

#[test]
fn reward_is_forward_progress_plus_bonus_minus_control_cost() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for id in LOCOMOTION_IDS {
        let mut env = env(id);
        let task = env.task().clone();
        env.reset(Some(9));
        let n = env.action_space().dim();
        let mut checked = 0;
        loop {
            let action: Vec<f32> = (0..n).map(|_| rng.random_range(-1.3..1.3)).collect();
            let x_before = env.mujoco_state().0[0];
            let step = env.step(&action).unwrap();
            let x_after = env.mujoco_state().0[0];
            let ctrl: f32 = action.iter().map(|a| a.clamp(-1.0, 1.0).powi(2)).sum();
            let bonus = match (&task.healthy, step.terminated) {
                (Some(h), false) => h.reward,
                _ => 0.0,
            };
            let expected =
                (x_after - x_before) / task.control_period + bonus - task.ctrl_cost_weight * ctrl;
            let terms = env.last_reward_terms().unwrap();
            assert_eq!(terms.total(), step.reward);
            assert_eq!(terms.healthy_bonus, bonus);
            assert!(
                (step.reward - expected).abs() < 1e-4 * (1.0 + expected.abs()),
                "{id}: reward {} vs {expected}",
                step.reward
            );
            checked += 1;
            if step.terminated || step.truncated {
                break;
            }
        }
        assert!(checked > 3, "{id}");
    }
}

#[test]
fn unhealthy_hopper_and_walker_terminate_and_the_cheetah_runs_to_the_limit() {
    for (id, pitch) in [("hopper-like-v0", 0.3), ("walker2d-like-v0", 1.2)] {
        let mut env = env(id);
        env.reset(Some(0));
        let mut qpos = env.initial_qpos();
        qpos[2] = pitch;
        let n = qpos.len();
        env.set_mujoco_state(&qpos, &vec![0.0; n]);
        let step = env.step(&vec![0.0; n - 3]).unwrap();
        assert!(step.terminated && !step.truncated, "{id}");
        assert!(matches!(
            env.step(&vec![0.0; n - 3]),
            Err(EnvError::NotReset { .. })
        ));
    }
    let mut env = env("halfcheetah-like-v0");
    env.reset(Some(0));
    let mut steps = 0;
    loop {
        let step = env.step(&[0.5, -0.5, 0.2, 0.1, -0.3, 0.0]).unwrap();
        steps += 1;
        assert!(!step.terminated);
        if step.truncated {
            break;
        }
    }
    assert_eq!(steps, 1000);
}

#[test]
fn bad_actions_are_errors_and_leave_the_state_untouched() {
    let mut env = env("walker2d-like-v0");
    assert!(matches!(
        env.step(&[0.0; 6]),
        Err(EnvError::NotReset { .. })
    ));
    env.reset(Some(0));
    let before = env.mujoco_state();
    let err = env.step(&[0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(err.to_string().contains("not finite"), "{err}");
    assert!(matches!(
        env.step(&[0.0; 3]),
        Err(EnvError::ActionShape {
            expected: 6,
            got: 3,
            ..
        })
    ));
    assert_eq!(env.mujoco_state(), before);
}

#[test]
fn episodes_are_deterministic_for_a_seed() {
    let rollout = |id: &str, seed: u64, warm_up: bool| {
        let mut env = make(id).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        if warm_up {
            // An earlier episode must leave nothing behind (contacts, solver warm starts).
            env.reset(Some(99));
            for _ in 0..50 {
                if env
                    .step(&vec![0.7; env.action_space().dim()])
                    .unwrap()
                    .terminated
                {
                    break;
                }
            }
        }
        let mut trace = env.reset(Some(seed));
        for _ in 0..200 {
            let a: Vec<f32> = (0..env.action_space().dim())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let step = env.step(&a).unwrap();
            trace.extend(step.observation);
            trace.push(step.reward);
            if step.terminated || step.truncated {
                trace.extend(env.reset(None));
            }
        }
        trace
    };
    for id in LOCOMOTION_IDS {
        let a = rollout(id, 7, false);
        assert_eq!(a, rollout(id, 7, false), "{id}");
        assert_eq!(
            a,
            rollout(id, 7, true),
            "{id}: history leaked into the episode"
        );
        assert_ne!(a, rollout(id, 8, false), "{id}");
    }
}

#[test]
fn the_delayed_variant_pays_the_whole_return_on_the_last_step() {
    for id in [
        "hopper-like-v0",
        "halfcheetah-like-v0",
        "maze2d-umaze-dense-v1",
    ] {
        let mut dense = make(id).unwrap();
        let mut delayed = make(&format!("{id}-delayed")).unwrap();
        assert_eq!(delayed.id(), format!("{id}-delayed"));
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for episode in 0..3 {
            dense.reset(Some(episode));
            delayed.reset(Some(episode));
            let mut total = 0.0f64;
            loop {
                let a: Vec<f32> = (0..dense.action_space().dim())
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let d = dense.step(&a).unwrap();
                let s = delayed.step(&a).unwrap();
                assert_eq!(d.observation, s.observation);
                assert_eq!((d.terminated, d.truncated), (s.terminated, s.truncated));
                total += f64::from(d.reward);
                if d.terminated || d.truncated {
                    assert!((f64::from(s.reward) - total).abs() < 1e-3, "{id}");
                    break;
                }
                assert_eq!(s.reward, 0.0);
            }
        }
    }
}

#[test]
fn built_in_morphologies_are_valid() {
    for id in LOCOMOTION_IDS {
        let task = locomotion::task(id).unwrap();
        task.morphology.validate().unwrap();
        assert_eq!(task.id, id);
    }
}

#[test]
fn observed_velocities_are_clipped_to_ten_for_hopper_and_walker_only() {
    for (id, clipped) in [
        ("hopper-like-v0", true),
        ("walker2d-like-v0", true),
        ("halfcheetah-like-v0", false),
    ] {
        let env = env(id);
        let qpos = env.initial_qpos();
        let mut qvel = vec![0.0; qpos.len()];
        qvel[0] = 15.0;
        qvel[2] = -12.5;
        qvel[3] = 9.5;
        let obs = env.observe(&qpos, &qvel);
        let v = &obs[qpos.len() - 1..];
        let want = if clipped {
            [10.0, 0.0, -10.0, 9.5]
        } else {
            [15.0, 0.0, -12.5, 9.5]
        };
        assert_eq!(&v[..4], &want, "{id}");
        // Positions are never clipped.
        assert_eq!(&obs[..qpos.len() - 1], &qpos[1..], "{id}");
    }
}

#[test]
fn health_limits_are_gymnasiums_open_intervals() {
    let hopper = locomotion::task("hopper-like-v0").unwrap().healthy.unwrap();
    let walker = locomotion::task("walker2d-like-v0")
        .unwrap()
        .healthy
        .unwrap();
    let q = |z: f32, pitch: f32, joint: f32| vec![0.0, z, pitch, joint, 0.0, 0.0];
    let v = |w: f32| vec![0.0, 0.0, 0.0, w, 0.0, 0.0];
    // Hopper: z > 0.7, |pitch| < 0.2, every |qpos[2..]| and |qvel| < 100.
    assert!(hopper.check(&q(0.71, 0.0, 0.0), &v(0.0)));
    assert!(!hopper.check(&q(0.69, 0.0, 0.0), &v(0.0)));
    assert!(
        hopper.check(&q(5.0, 0.19, 0.0), &v(0.0)),
        "no upper z limit"
    );
    assert!(!hopper.check(&q(1.2, -0.21, 0.0), &v(0.0)));
    assert!(hopper.check(&q(1.2, 0.0, 99.0), &v(-99.0)));
    assert!(
        !hopper.check(&q(1.2, 0.0, 100.5), &v(0.0)),
        "joint angle out of the state range"
    );
    assert!(
        !hopper.check(&q(1.2, 0.0, 0.0), &v(-100.5)),
        "velocity out of the state range"
    );
    // Walker2d: 0.8 < z < 2, |pitch| < 1, no state range.
    let w = |z: f32, pitch: f32| vec![0.0, z, pitch, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let still = vec![0.0; 9];
    assert!(walker.check(&w(0.81, 0.0), &still));
    assert!(!walker.check(&w(0.79, 0.0), &still));
    assert!(walker.check(&w(1.99, 0.99), &still));
    assert!(!walker.check(&w(2.01, 0.0), &still));
    assert!(!walker.check(&w(1.2, -1.01), &still));
    assert!(walker.check(
        &w(1.2, 0.0),
        &[0.0, 0.0, 0.0, 500.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    ));
}

#[test]
fn termination_is_decided_on_the_post_step_state() {
    // The hopper in the air (no contact) pitching at 5 rad/s: 8 ms carry the pitch by 0.04.
    let mut hopper = env("hopper-like-v0");
    let mut pose = |pitch: f32, rate: f32| {
        hopper.reset(Some(0));
        let mut qpos = hopper.initial_qpos();
        qpos[1] = 2.5;
        qpos[2] = pitch;
        let mut qvel = vec![0.0; qpos.len()];
        qvel[2] = rate;
        hopper.set_mujoco_state(&qpos, &qvel);
        let step = hopper.step(&[0.0; 3]).unwrap();
        let bonus = hopper.last_reward_terms().unwrap().healthy_bonus;
        (step, hopper.mujoco_state().0[2], bonus)
    };
    // Healthy before, unhealthy after: terminated, and no healthy bonus for that step.
    let (step, after, bonus) = pose(0.19, 5.0);
    assert!(after > 0.2, "{after}");
    assert!(step.terminated && !step.truncated);
    assert_eq!(bonus, 0.0);
    // Unhealthy before, healthy after: the episode goes on, with its bonus.
    let (step, after, bonus) = pose(0.21, -5.0);
    assert!(after < 0.2, "{after}");
    assert!(!step.terminated);
    assert_eq!(bonus, 1.0);
}

#[test]
fn a_reset_mid_episode_clears_the_delayed_return() {
    for id in ["hopper-like-v0", "maze2d-umaze-dense-v1"] {
        let mut dense = make(id).unwrap();
        let mut delayed = make(&format!("{id}-delayed")).unwrap();
        let dim = dense.action_space().dim();
        let action = vec![0.0; dim];
        // Half an episode, then a reset: what it earned must not reach the next episode.
        delayed.reset(Some(1));
        for _ in 0..20 {
            assert!(!delayed.step(&action).unwrap().truncated);
        }
        delayed.reset(Some(2));
        dense.reset(Some(2));
        let mut total = 0.0f64;
        loop {
            let d = dense.step(&action).unwrap();
            let s = delayed.step(&action).unwrap();
            total += f64::from(d.reward);
            if d.terminated || d.truncated {
                assert!(
                    (f64::from(s.reward) - total).abs() < 1e-3,
                    "{id}: {} vs {total}",
                    s.reward
                );
                break;
            }
        }
    }
}
