//! The reference harnesses of experiments/anchors/, run beside each measurement.

use std::path::PathBuf;

use anyhow::{Context, Result};
use qtbench_agent::precision::MatmulPrecision;
use qtbench_agent::DeviceChoice;

/// `field` of an anchor's JSON line, which `script` must have printed.
pub(crate) fn number(value: &serde_json::Value, script: &str, field: &str) -> Result<f64> {
    value[field]
        .as_f64()
        .with_context(|| format!("anchor {script}: no `{field}` in {value}"))
}

/// The reference harnesses of experiments/anchors/, run with the given Python.
pub(crate) struct Anchors {
    python: PathBuf,
    scripts: PathBuf,
    root: PathBuf,
    /// Where `bench` measures: the training anchors run on PyTorch's counterpart of it...
    device: DeviceChoice,
    /// ...unless `--anchor-device` names another.
    anchor_device: Option<String>,
}

impl Anchors {
    pub(crate) fn new(
        python: Option<PathBuf>,
        root: &str,
        scripts: Option<PathBuf>,
        device: DeviceChoice,
        anchor_device: Option<String>,
    ) -> Result<Option<Self>> {
        let Some(python) = python else {
            return Ok(None);
        };
        let root = match root.strip_prefix("~/") {
            Some(rest) => PathBuf::from(std::env::var("HOME")?).join(rest),
            None => PathBuf::from(root),
        };
        let scripts = scripts.unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("experiments/anchors")
        });
        anyhow::ensure!(
            scripts.join("qt_step.py").exists(),
            "no anchor harnesses in {} (--anchor-scripts names another folder)",
            scripts.display()
        );
        Ok(Some(Self {
            python,
            scripts,
            root,
            device,
            anchor_device,
        }))
    }

    /// Runs `script` with `args` and `threads` threads; returns `field` of its JSON line.
    pub(crate) fn run(
        &self,
        script: &str,
        args: &[String],
        threads: usize,
        field: &str,
    ) -> Result<f64> {
        number(&self.run_json(script, args, threads)?, script, field)
    }

    /// Runs `script` with `args` and `threads` threads; returns its (last) JSON line.
    pub(crate) fn run_json(
        &self,
        script: &str,
        args: &[String],
        threads: usize,
    ) -> Result<serde_json::Value> {
        let out = std::process::Command::new(&self.python)
            .arg(self.scripts.join(script))
            .args(args)
            .env("OMP_NUM_THREADS", threads.to_string())
            .output()
            .with_context(|| format!("running {} {script}", self.python.display()))?;
        anyhow::ensure!(
            out.status.success(),
            "anchor {script} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text.lines().last().unwrap_or_default();
        serde_json::from_str(line).with_context(|| format!("anchor {script} printed {line}"))
    }

    /// ms per step of the reference trainer for a `bench train` config, and for CQL also
    /// PyTorch's GEMM rate (GFLOP/s) on the critics' dominant shape, measured in that run.
    pub(crate) fn train_step(
        &self,
        config: &str,
        threads: usize,
        precision: MatmulPrecision,
    ) -> Result<(f64, Option<f64>)> {
        let t = threads.to_string();
        let device = self.train_device()?;
        let precision = ["--precision".to_string(), precision.to_string()];
        if config == "cql" {
            let corl = self.root.join("CORL").display().to_string();
            let script = "cql_step.py";
            let value = self.run_json(
                script,
                &[
                    "--corl".into(),
                    corl,
                    "--threads".into(),
                    t,
                    "--device".into(),
                    device.clone(),
                    precision[0].clone(),
                    precision[1].clone(),
                ],
                threads,
            )?;
            Ok((
                number(&value, script, "ms_per_step")?,
                value["gemm_gflops"].as_f64(),
            ))
        } else if config == "td3bc" || config == "iql" {
            let corl = self.root.join("CORL").display().to_string();
            self.run(
                "markovian_step.py",
                &[
                    "--corl".into(),
                    corl,
                    "--method".into(),
                    config.into(),
                    "--threads".into(),
                    t,
                    "--device".into(),
                    device.clone(),
                    precision[0].clone(),
                    precision[1].clone(),
                ],
                threads,
                "ms_per_step",
            )
            .map(|ms| (ms, None))
        } else {
            let qt = self.root.join("QT").display().to_string();
            self.run(
                "qt_step.py",
                &[
                    "--qt".into(),
                    qt,
                    "--config".into(),
                    config.into(),
                    "--threads".into(),
                    t,
                    "--device".into(),
                    device.clone(),
                    precision[0].clone(),
                    precision[1].clone(),
                ],
                threads,
                "ms_per_step",
            )
            .map(|ms| (ms, None))
        }
    }

    /// Where PyTorch runs the training anchors.
    pub(crate) fn train_device(&self) -> Result<String> {
        match &self.anchor_device {
            Some(named) => Ok(named.clone()),
            None => torch_device(self.device),
        }
    }

    /// Steps/s of a Gymnasium env or D4RL's point model (`point-umaze`), stepped from Python.
    pub(crate) fn env_rate(&self, env: &str, steps: usize) -> Result<f64> {
        self.env_loop(env, steps, false)
    }

    /// Steps/s of a Gymnasium body's MuJoCo model stepped in C (`mujoco.rollout`): the
    /// physics-only anchor, no Python per step.
    pub(crate) fn rollout_rate(&self, env: &str, steps: usize) -> Result<f64> {
        self.env_loop(env, steps, true)
    }

    fn env_loop(&self, env: &str, steps: usize, rollout: bool) -> Result<f64> {
        let mut args = vec![
            "--env".to_string(),
            env.into(),
            "--steps".into(),
            steps.to_string(),
        ];
        if rollout {
            args.push("--rollout".into());
        }
        self.run("env_loop.py", &args, 1, "steps_per_s")
    }
}

/// The PyTorch device beside `device`, so that a same-run ratio compares like with like.
pub(crate) fn torch_device(device: DeviceChoice) -> Result<String> {
    match device {
        DeviceChoice::Cpu | DeviceChoice::NdArray => Ok("cpu".into()),
        DeviceChoice::Cuda(index) => Ok(format!("cuda:{index}")),
        other => anyhow::bail!(
            "PyTorch has no backend for `{other}`: name where its anchors run with \
             --anchor-device (e.g. cuda:0, the same GPU through CUDA)"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_default_to_pytorch_on_the_same_device_and_ask_where_it_has_none() {
        assert_eq!(torch_device(DeviceChoice::Cpu).unwrap(), "cpu");
        assert_eq!(torch_device(DeviceChoice::NdArray).unwrap(), "cpu");
        assert_eq!(torch_device(DeviceChoice::Cuda(1)).unwrap(), "cuda:1");
        for adapter in [DeviceChoice::Vulkan(Some(0)), DeviceChoice::Wgpu(None)] {
            let err = torch_device(adapter).unwrap_err().to_string();
            assert!(err.contains(&adapter.to_string()), "{err}");
            assert!(err.contains("--anchor-device"), "{err}");
        }
    }
}
