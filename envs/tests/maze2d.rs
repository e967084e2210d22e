//! Physics and task checks of the maze2d environments against D4RL's MuJoCo model.

use qtbench_envs::maze2d::{
    implicit_damped_velocity, Maze2dEnv, MazeLayout, BALL_MASS, BALL_RADIUS, DT, JOINT_DAMPING,
    LAYOUT_NAMES,
};
use qtbench_envs::{make_maze2d, Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn sparse(name: &str) -> Maze2dEnv {
    let layout = MazeLayout::by_name(name).unwrap();
    make_maze2d(&format!("maze2d-{name}-v{}", layout.version)).unwrap()
}

#[test]
fn ball_mass_and_the_mujoco_reference_step() {
    assert!((BALL_MASS - 4.18879).abs() < 1e-4);
    // MuJoCo 4.0, same model: from v = 1 with F = 50, one Euler step gives v' = 1.1167003.
    assert!((implicit_damped_velocity(1.0, 50.0) - 1.1167003).abs() < 1e-6);
}

/// Closed form of the implicit-Euler damped point mass under a constant force:
/// v_n = v∞ + (v0 − v∞)·rⁿ with r = M/(M + dt·b), v∞ = F/b, and x_n = x0 + dt·Σ_{k=1..n} v_k.
fn analytic(x0: f64, v0: f64, force: f64, n: u32) -> (f64, f64) {
    let (m, b, dt) = (BALL_MASS as f64, JOINT_DAMPING as f64, DT as f64);
    let r = m / (m + dt * b);
    let v_inf = force / b;
    let v = v_inf + (v0 - v_inf) * r.powi(n as i32);
    let sum_v = n as f64 * v_inf + (v0 - v_inf) * r * (1.0 - r.powi(n as i32)) / (1.0 - r);
    (x0 + dt * sum_v, v)
}

#[test]
fn free_motion_matches_the_analytic_damped_point_mass() {
    // Open maze, centre (2, 3): 1.4 from any wall after the radius; in 40 steps the ball
    // travels ≈ 0.7 and stays clear.
    let mut env = sparse("open");
    let start = [2.0f32, 3.0, 0.5, -0.8];
    env.set_state(start);
    let action = [0.3f32, 0.2];
    let tolerance = 1e-4; // f32 physics against an f64 closed form over 40 steps
    for n in 1..=40u32 {
        let s = env.simulate(&action).unwrap();
        let (x, vx) = analytic(start[0] as f64, start[2] as f64, 100.0 * 0.3, n);
        let (y, vy) = analytic(start[1] as f64, start[3] as f64, 100.0 * 0.2, n);
        for (got, want, what) in [
            (s[0], x, "x"),
            (s[1], y, "y"),
            (s[2], vx, "vx"),
            (s[3], vy, "vy"),
        ] {
            assert!(
                (got as f64 - want).abs() < tolerance,
                "step {n}: {what} = {got}, analytic {want}"
            );
        }
    }
    // Unforced, the velocity decays by exactly r each step.
    env.set_state([2.0, 3.0, 1.0, 0.0]);
    let s = env.simulate(&[0.0, 0.0]).unwrap();
    assert!((s[2] - BALL_MASS / (BALL_MASS + DT * JOINT_DAMPING)).abs() < 1e-6);
}

#[test]
fn velocity_is_clipped_to_five_before_the_step() {
    let mut env = sparse("open");
    env.set_state([2.0, 3.0, 9.0, -7.0]);
    let s = env.simulate(&[0.0, 0.0]).unwrap();
    let decayed = implicit_damped_velocity(5.0, 0.0);
    assert!((s[2] - decayed).abs() < 1e-5, "{s:?}");
    assert!((s[3] + decayed).abs() < 1e-5, "{s:?}");
    assert!((s[0] - (2.0 + DT * decayed)).abs() < 1e-5);
}

#[test]
fn actions_are_clipped_to_the_unit_box() {
    let mut a = sparse("open");
    let mut b = sparse("open");
    a.set_state([2.0, 3.0, 0.0, 0.0]);
    b.set_state([2.0, 3.0, 0.0, 0.0]);
    assert_eq!(
        a.simulate(&[7.0, -3.0]).unwrap(),
        b.simulate(&[1.0, -1.0]).unwrap()
    );
}

#[test]
fn no_wall_penetration_under_random_full_force_rollouts() {
    // Every step of 40 episodes per maze, actions at full force (a corner of the box), each
    // held for a random 1-30 steps so the ball reaches top speed and slams into walls.
    let max_penetration = 0.005; // rapier's allowed linear error (slop); 5 % of the radius
    for name in LAYOUT_NAMES {
        let mut env = sparse(name);
        let layout = env.layout().clone();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst = f32::INFINITY;
        for episode in 0..40 {
            env.reset(Some(episode));
            let mut action = [1.0f32, 1.0];
            let mut hold = 0;
            for t in 0..layout.max_episode_steps {
                if hold == 0 {
                    action = [
                        if rng.random_bool(0.5) { 1.0 } else { -1.0 },
                        if rng.random_bool(0.5) { 1.0 } else { -1.0 },
                    ];
                    hold = rng.random_range(1..30);
                }
                hold -= 1;
                let step = env.step(&action).unwrap();
                let p = [step.observation[0], step.observation[1]];
                let clearance = layout.distance_to_walls(p) - BALL_RADIUS;
                worst = worst.min(clearance);
                assert!(
                    clearance > -max_penetration,
                    "{name} episode {episode} step {t}: ball at {p:?} penetrates a wall by {}",
                    -clearance
                );
                assert!(step.observation.iter().all(|v| v.is_finite()));
            }
        }
        eprintln!("{name}: smallest wall clearance {worst:.5}");
    }
}

#[test]
fn reward_is_computed_from_the_post_step_state() {
    for reward_kind in ["", "-dense"] {
        let mut env = make_maze2d(&format!("maze2d-umaze{reward_kind}-v1")).unwrap();
        let mut obs = env.reset(Some(3));
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..300 {
            let action = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let step = env.step(&action).unwrap();
            let post = [step.observation[0], step.observation[1]];
            assert_eq!(step.reward, env.reward_at(post));
            assert_ne!(post, [obs[0], obs[1]]);
            obs = step.observation;
        }
    }
    // A ball placed 0.45 from the goal and moving away at 10 cm/step crosses the 0.5 threshold
    // during the step: the post-step state decides, so the reward is 0.
    let mut env = sparse("open");
    env.reset(Some(0));
    assert_eq!(env.goal(), [2.2, 3.2]);
    env.set_state([2.65, 3.2, 5.0, 0.0]);
    assert_eq!(env.step(&[1.0, 0.0]).unwrap().reward, 0.0);
}

#[test]
fn sparse_and_dense_rewards_at_known_points() {
    let sparse_env = sparse("umaze");
    let dense_env = make_maze2d("maze2d-umaze-dense-v1").unwrap();
    let goal = sparse_env.goal();
    assert_eq!(goal, [1.2, 1.2]);
    let cases = [
        ([1.2, 1.2], 1.0, 1.0f32),
        ([1.69, 1.2], 1.0, (-0.49f32).exp()),
        ([1.2, 1.71], 0.0, (-0.51f32).exp()),
        // The goal cell's centre is 0.2·√2 from D4RL's goal.
        ([1.0, 1.0], 1.0, (-(0.08f32).sqrt()).exp()),
        ([3.2, 3.2], 0.0, (-(8.0f32).sqrt()).exp()),
    ];
    for (p, s, d) in cases {
        assert_eq!(sparse_env.reward_at(p), s, "sparse at {p:?}");
        assert!((dense_env.reward_at(p) - d).abs() < 1e-6, "dense at {p:?}");
    }
}

#[test]
fn goals_and_resets_keep_d4rls_place_relative_to_the_walls() {
    // D4RL's goal is the goal cell's integer qpos, 0.2 past the centre towards +row/+col:
    // (hand-computed) 0.3 from the nearest wall in umaze, medium and large, whose goal cells
    // have a wall on their +row side, and 1.3 in the open room.
    for (name, goal, clearance) in [
        ("open", [2.2, 3.2], 1.3),
        ("umaze", [1.2, 1.2], 0.3),
        ("medium", [6.2, 6.2], 0.3),
        ("large", [7.2, 9.2], 0.3),
    ] {
        let env = sparse(name);
        assert_eq!(env.goal(), goal, "{name}");
        let d = env.layout().distance_to_walls(goal);
        assert!((d - clearance).abs() < 1e-5, "{name}: {d}");
    }
    // So the sparse reward's 0.5 disc reaches 0.2 into umaze's wall (2,1): its reachable part
    // is smaller than a disc around the cell centre, which only touched the walls.
    let env = sparse("umaze");
    let inside_wall = [1.6, 1.2];
    assert_eq!(env.layout().cell_at(inside_wall), Some((2, 1)));
    assert!(env.layout().is_wall((2, 1)));
    assert_eq!(env.reward_at(inside_wall), 1.0);
    // Resets in umaze's bottom-left cell (3,1): x ∈ [3.1, 3.3], y ∈ [1.1, 1.3], so the ball
    // starts 0.2–0.4 from the +row wall (x = 3.5) and 0.6–0.8 from the −col wall (y = 0.5).
    let mut env = sparse("umaze");
    let mut extremes = [f32::INFINITY, f32::NEG_INFINITY];
    for seed in 0..2000 {
        let obs = env.reset(Some(seed));
        if env.layout().cell_at([obs[0], obs[1]]) == Some((3, 1)) {
            let to_wall = 3.5 - obs[0];
            assert!((0.2 - 1e-6..=0.4 + 1e-6).contains(&to_wall), "{to_wall}");
            assert!(
                (0.6 - 1e-6..=0.8 + 1e-6).contains(&(obs[1] - 0.5)),
                "{obs:?}"
            );
            extremes = [extremes[0].min(to_wall), extremes[1].max(to_wall)];
        }
    }
    assert!(extremes[0] < 0.22 && extremes[1] > 0.38, "{extremes:?}");
}

#[test]
fn reset_follows_d4rl_distribution_and_seeds() {
    let mut env = sparse("medium");
    let layout = env.layout().clone();
    let cells = layout.free_cells();
    let mut seen = std::collections::HashSet::new();
    for seed in 0..400 {
        let obs = env.reset(Some(seed));
        let cell = layout.cell_at([obs[0], obs[1]]).unwrap();
        assert!(cells.contains(&cell));
        // D4RL resets to the cell's integer qpos ± 0.1: 0.1 to 0.3 past the centre.
        let offset = [obs[0] - cell.0 as f32, obs[1] - cell.1 as f32];
        assert!(
            offset.iter().all(|o| (0.1 - 1e-6..=0.3 + 1e-6).contains(o)),
            "{offset:?}"
        );
        assert!(obs[2].abs() < 0.6 && obs[3].abs() < 0.6);
        seen.insert(cell);
    }
    assert_eq!(seen.len(), cells.len(), "every free cell is a start");
    assert_eq!(env.reset(Some(9)), env.reset(Some(9)));
    assert_ne!(env.reset(Some(9)), env.reset(Some(10)));
}

#[test]
fn episodes_truncate_at_the_d4rl_limit_and_never_terminate() {
    for (name, limit) in [
        ("open", 150),
        ("umaze", 300),
        ("medium", 600),
        ("large", 800),
    ] {
        let mut env = sparse(name);
        assert_eq!(env.max_episode_steps(), limit);
        env.reset(Some(1));
        for t in 1..=limit {
            let step = env.step(&[0.1, -0.1]).unwrap();
            assert!(!step.terminated);
            assert_eq!(step.truncated, t == limit, "{name} step {t}");
        }
        // A truncated episode is over: stepping on needs a reset, as for the bodies.
        assert!(matches!(
            env.step(&[0.1, -0.1]),
            Err(EnvError::NotReset { .. })
        ));
        env.reset(None);
        assert!(env.step(&[0.1, -0.1]).is_ok());
    }
}

#[test]
fn bad_actions_are_rejected_and_leave_the_state_untouched() {
    let mut env = sparse("umaze");
    assert!(matches!(
        env.step(&[0.0, 0.0]),
        Err(EnvError::NotReset { .. })
    ));
    env.reset(Some(0));
    let before = env.state();
    let err = env.step(&[f32::NAN, 0.0]).unwrap_err();
    assert!(
        matches!(err, EnvError::NonFiniteAction { index: 0, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("maze2d-umaze-v1"));
    assert!(matches!(
        env.step(&[0.0, f32::INFINITY]),
        Err(EnvError::NonFiniteAction { index: 1, .. })
    ));
    assert!(matches!(
        env.step(&[0.0]),
        Err(EnvError::ActionShape {
            expected: 2,
            got: 1,
            ..
        })
    ));
    assert_eq!(env.state(), before);
}

#[test]
fn same_seed_and_actions_give_bitwise_identical_trajectories() {
    let run = |seed| {
        let mut env = sparse("large");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut trace = env.reset(Some(seed));
        for _ in 0..800 {
            let a = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            trace.extend(env.step(&a).unwrap().observation);
        }
        trace
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4), run(5));
}
