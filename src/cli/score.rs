//! `facebridge score`: the ground-truth quality table of the retargeting method.
//!
//! Loads a rig and a blendshape set over its mesh, then runs [`crate::score`]: first the
//! generalisation table ([`crate::score::takes`]: the shipped shapes left out one at a time,
//! mixes, random combinations, head motion with noise, the simulator's own performance, warped
//! performers with the rig as actor and calibrated by [`crate::calibrate::fit`]; the reference
//! rows; lips and blinks; the goals), then the static grid of every clustering variant on the
//! shipped shapes and a few mixes. Prints the Markdown that `docs/quality.md` holds.

use std::path::PathBuf;

use clap::Args;

use super::{CliError, Globals};
use crate::rig::{Blendshapes, Rig};
use crate::score::gaps::{score_gaps, GapScoreConfig};
use crate::score::takes::{generalisation, product_calibration, GeneralisationOptions, TakeSize};
use crate::score::{score_rig, standard_expressions, standard_methods};

/// Raw flags of `facebridge score`.
#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// Rig file (TOML, docs/rigs.md) whose mesh the blendshapes belong to.
    #[arg(long, value_name = "FILE", default_value = "configs/rigs/ict.toml")]
    pub rig: PathBuf,

    /// Sparse blendshape file (.fbbs) over the rig's mesh: the ground truth.
    #[arg(
        long,
        value_name = "FILE",
        default_value = "assets/ict_facekit/expressions.fbbs"
    )]
    pub blendshapes: PathBuf,

    /// Also write the Markdown table to this file (it is always printed to stdout).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,

    /// Small takes (a few frames each; what the tests run): quick, but not the published table.
    #[arg(long)]
    pub small: bool,

    /// Skip the static grid of every clustering variant (print the generalisation table only).
    #[arg(long)]
    pub no_grid: bool,
    /// Also score the gap policy (hold against fill) on the simulator's performance with this
    /// fraction of frames occluded per marker (0 < F <= 0.25; dropout runs of up to 0.2 s).
    #[arg(long, value_name = "F")]
    pub occlusion: Option<f32>,

    /// Also measure the One Euro filter: jitter on a still face against lag on a jaw step and a
    /// fast jaw opening, at 240 Hz with 0.2 mm marker noise, for a few parameter settings.
    #[arg(long)]
    pub smoothing: bool,
}

/// Validated configuration of `facebridge score`.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreConfig {
    pub rig: PathBuf,
    pub blendshapes: PathBuf,
    pub out: Option<PathBuf>,
    pub size: TakeSize,
    pub grid: bool,
    /// Occlusion fraction of the gap score (`None`: not run).
    pub occlusion: Option<f32>,
    /// Run the smoothing measurement.
    pub smoothing: bool,
}

impl ScoreArgs {
    /// Checks the flags (the files themselves are checked when loaded).
    pub fn into_config(self) -> Result<ScoreConfig, CliError> {
        if self.rig.as_os_str().is_empty() {
            return Err(CliError::usage("--rig: expected a rig file path"));
        }
        if self.blendshapes.as_os_str().is_empty() {
            return Err(CliError::usage(
                "--blendshapes: expected a blendshape file path",
            ));
        }
        if let Some(f) = self.occlusion {
            if f.is_nan() || f <= 0.0 || f > crate::sim::performance::MAX_OCCLUSION {
                return Err(CliError::usage(format!(
                    "--occlusion: expected a fraction in (0, 0.25], got {f}"
                )));
            }
        }
        Ok(ScoreConfig {
            rig: self.rig,
            blendshapes: self.blendshapes,
            out: self.out,
            size: if self.small {
                TakeSize::Small
            } else {
                TakeSize::Full
            },
            grid: !self.no_grid,
            occlusion: self.occlusion,
            smoothing: self.smoothing,
        })
    }
}

/// Runs the score and prints the table.
pub fn run(config: ScoreConfig, _globals: Globals) -> Result<(), CliError> {
    let rig = Rig::load(&config.rig).map_err(|e| CliError::usage(e.to_string()))?;
    let shapes = Blendshapes::load(&config.blendshapes)
        .map_err(|e| CliError::usage(e.to_string()))?
        .to_metres();
    if shapes.vertex_count() != rig.mesh.vertex_count() {
        return Err(CliError::usage(format!(
            "{}: blendshapes are for {} vertices but rig {} has {}",
            config.blendshapes.display(),
            shapes.vertex_count(),
            config.rig.display(),
            rig.mesh.vertex_count()
        )));
    }
    let runtime = |e| CliError::runtime(format!("{}: {e}", config.rig.display()));
    let calibrate = product_calibration(&rig);
    let general = generalisation(
        &rig,
        &shapes,
        &GeneralisationOptions::standard(config.size),
        Some(&calibrate),
    )
    .map_err(runtime)?;
    let mut text = format!("### Generalisation\n\n{}", general.to_markdown());
    if config.grid {
        let expressions = standard_expressions(&shapes);
        let report =
            score_rig(&rig, &shapes, &expressions, &standard_methods()).map_err(runtime)?;
        text.push_str("\n### Static grid (identity retarget, no head motion, no noise)\n\n");
        text.push_str(&report.to_markdown());
    }
    if let Some(occlusion) = config.occlusion {
        let gaps = score_gaps(
            &rig,
            &shapes,
            GapScoreConfig {
                occlusion,
                ..GapScoreConfig::default()
            },
        )
        .map_err(|e| CliError::runtime(format!("{}: gap score: {e}", config.rig.display())))?;
        text.push('\n');
        text.push_str(&gaps.to_markdown());
    }
    if config.smoothing {
        let rows = crate::score::smoothing::measure(
            &rig,
            &shapes,
            &crate::score::smoothing::standard_settings(),
        )
        .map_err(|e| CliError::runtime(format!("{}: smoothing: {e}", config.rig.display())))?;
        text.push('\n');
        text.push_str(&crate::score::smoothing::to_markdown(&rows));
    }
    print!("{text}");
    if let Some(path) = &config.out {
        std::fs::write(path, &text)
            .map_err(|e| CliError::runtime(format!("{}: cannot write: {e}", path.display())))?;
    }
    Ok(())
}
