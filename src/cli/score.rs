//! `facebridge score`: the ground-truth quality table of the retargeting method.
//!
//! Loads a rig and a blendshape set over its mesh, then runs [`crate::score`]: feature points
//! sampled from each expression, retargeted onto the rig itself, the mesh deformed and compared
//! with the true expression mesh. Prints the Markdown table that `docs/quality.md` holds.

use std::path::PathBuf;

use clap::Args;

use super::{CliError, Globals};
use crate::rig::{Blendshapes, Rig};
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
}

/// Validated configuration of `facebridge score`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScoreConfig {
    pub rig: PathBuf,
    pub blendshapes: PathBuf,
    pub out: Option<PathBuf>,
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
        Ok(ScoreConfig {
            rig: self.rig,
            blendshapes: self.blendshapes,
            out: self.out,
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
    let expressions = standard_expressions(&shapes);
    let report = score_rig(&rig, &shapes, &expressions, &standard_methods())
        .map_err(|e| CliError::runtime(format!("{}: {e}", config.rig.display())))?;
    let text = report.to_markdown();
    print!("{text}");
    if let Some(path) = &config.out {
        std::fs::write(path, &text)
            .map_err(|e| CliError::runtime(format!("{}: cannot write: {e}", path.display())))?;
    }
    Ok(())
}
