//! The critic report on hand-built data, where every number it gives is known.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Tensor};
use qtbench_agent::critic::CriticConfig;
use qtbench_agent::ctp::CtpConfig;
use qtbench_agent::{CriticProbe, SamplerConfig, WindowSampler};
use qtbench_datasets::Transitions;

/// Zeroes every parameter except 1-element vectors (a Q network's output bias), set to `value`:
/// a critic that says `value` everywhere, or (value 0) a policy whose action is tanh(0) = 0.
struct Constant(f32);
impl ModuleMapper for Constant {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let value = self.0;
        param.map(|t| {
            if D == 1 && t.dims()[0] == 1 {
                t.zeros_like().add_scalar(value)
            } else {
                t.zeros_like()
            }
        })
    }
}

/// Two 5-step trajectories with all reward on the last step: 10 for the first (terminal), 4
/// for the second (time limit). Actions are (0.6, −0.8) throughout.
fn delayed_pair() -> Transitions {
    let mut data = Transitions::new(2, 2);
    for traj in 0..2 {
        for t in 0..5 {
            let x = [t as f32, traj as f32];
            data.observations.extend(x);
            data.next_observations.extend(x);
            data.actions.extend([0.6, -0.8]);
            let last = t == 4;
            data.rewards.push(match (traj, last) {
                (0, true) => 10.0,
                (1, true) => 4.0,
                _ => 0.0,
            });
            data.terminals.push(last && traj == 0);
            data.timeouts.push(last && traj == 1);
            data.goal_switches.push(false);
        }
    }
    data
}

/// A sampler with windows of `context` steps over [`delayed_pair`].
fn sampler(context: usize) -> WindowSampler {
    let config = SamplerConfig {
        context,
        rtg_scale: 1.0,
        max_timestep: 100,
        timeouts_are_terminal: false,
    };
    WindowSampler::from_transitions(&delayed_pair(), vec![0..5, 5..10], config, 0)
}

#[test]
fn the_report_measures_overestimation_on_terminal_trajectories_and_the_action_gap() {
    let device = Device::flex();
    let sampler = sampler(3);
    // γ = 1: the Monte-Carlo return is 10 at every step of the first trajectory, 4 of the second.
    let critic = CriticConfig::new(2, 2)
        .with_hidden(8)
        .init(&device)
        .map(&mut Constant(7.0));
    let policy = CtpConfig::new(2, 2)
        .with_hidden(8)
        .with_layers(1)
        .with_heads(1)
        .with_context(3)
        .init(&device)
        .map(&mut Constant(0.0));
    let probe = CriticProbe::new(&sampler, 1.0, 64, 3);
    let report = probe.report(&policy, Some(&critic), &device);
    assert!(report.positions > 64, "{} real steps", report.positions);
    for (name, q) in [
        ("data", report.q_data),
        ("policy", report.q_policy),
        ("zero", report.q_zero),
    ] {
        assert!((q - 7.0).abs() < 1e-5, "Q at {name} actions: {q}");
    }
    // Only the terminal trajectory's steps count: 7 − 10.
    assert!(
        (report.overestimate_terminal + 3.0).abs() < 1e-5,
        "{}",
        report.overestimate_terminal
    );
    assert!(
        report.mc_return > 4.0 && report.mc_return < 10.0,
        "{}",
        report.mc_return
    );
    // The zero action against (0.6, −0.8): RMS over dimensions √((0.36 + 0.64)/2).
    assert!(
        (report.action_rms_gap - 0.5f64.sqrt()).abs() < 1e-5,
        "{}",
        report.action_rms_gap
    );
    // Same seed, same windows, same report.
    let again = CriticProbe::new(&sampler, 1.0, 64, 3).report(&policy, Some(&critic), &device);
    assert_eq!(report.positions, again.positions);
    assert_eq!(report.mc_return, again.mc_return);
    // Without critics only the action gap is measured.
    let no_critic = probe.report(&policy, None, &device);
    assert!(no_critic.q_data.is_nan() && no_critic.q_policy.is_nan());
    assert_eq!(no_critic.action_rms_gap, report.action_rms_gap);
}

#[test]
fn discounted_returns_follow_each_trajectory_to_its_end() {
    let sampler = sampler(2);
    let g = sampler.discounted_returns(0.5);
    // 10 at the last step, halved per step back; the second trajectory starts afresh.
    let expected = [0.625, 1.25, 2.5, 5.0, 10.0, 0.25, 0.5, 1.0, 2.0, 4.0];
    assert_eq!(g, expected);
    assert!(sampler.ends_terminal(0) && !sampler.ends_terminal(1));
}
