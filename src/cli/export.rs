//! `facebridge export --avatar RIG --out avatar.glb`: the avatar as a skinned glTF 2.0 binary
//! whose joints points mode drives (format: [`crate::io::glb`]; convention: docs/osc.md).
//!
//! The weights are the bridge's own: the avatar's mask is clustered and quantised by
//! [`avatar_deformer`], the function the bridge's solver sets up with, with the `[solver]`
//! options of `--config` (default: the bridge's defaults). So a glTF engine skinning the file
//! with the points the bridge sends shows the mesh the bridge's mesh mode and OBJ output show.
//!
//! Exit code 0 on success, 1 when the file cannot be written, 2 for a bad rig or config.

use std::path::PathBuf;

use clap::Args;

use super::{CliError, Globals};
use crate::bridge::solver::{avatar_deformer, AvatarDeformer, Followers};
use crate::bridge::RawConfig;
use crate::deform::ClusterOptions;
use crate::io::glb::avatar_glb;
use crate::rig::Rig;

/// Raw flags of `facebridge export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Avatar rig: a shipped rig name (ict, mediapipe, lee_perry_smith) or a rig file (.toml).
    #[arg(long, value_name = "RIG", default_value = "ict")]
    pub avatar: String,

    /// The .glb file to write.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,

    /// Bridge config file whose [solver] section (cluster, k, falloff, radius_scale) sets the
    /// weights; use the one the bridge runs with. Default: the bridge's default solver options.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// Validated `export` settings.
#[derive(Debug, Clone)]
pub struct ExportConfig {
    pub avatar: PathBuf,
    pub out: PathBuf,
    pub cluster: ClusterOptions,
}

impl ExportArgs {
    /// Resolves the rig and reads the solver options.
    pub fn into_config(self) -> Result<ExportConfig, CliError> {
        let avatar = super::rig_flag("--avatar", &self.avatar)?;
        let cluster = match &self.config {
            None => ClusterOptions::default(),
            Some(path) => {
                let raw = RawConfig::load(path).map_err(|e| CliError::usage(e.to_string()))?;
                raw.validate()
                    .map_err(|e| CliError::usage(e.to_string()))?
                    .solver
                    .cluster
            }
        };
        if self.out.as_os_str().is_empty() {
            return Err(CliError::usage("--out: expected a file name"));
        }
        Ok(ExportConfig {
            avatar,
            out: self.out,
            cluster,
        })
    }
}

/// What [`export`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportSummary {
    pub vertices: usize,
    /// Vertices no (non-degenerate) triangle uses: importers that keep only used vertices
    /// (Blender's) renumber the rest, so mesh-mode receivers cannot address them by index.
    pub unused_vertices: usize,
    pub joints: usize,
    pub bytes: usize,
}

/// What the exported weights extend to: the mask and the cuts that follow its rims without a
/// jaw (`[sockets]`: plain feature-point weights): a glTF skin's joints follow the feature
/// points, which cannot turn the jaw's parts about their hinge (docs/bridge.md, export). The
/// lids' stop is not the glTF's: the points the bridge sends are already stopped.
pub const FOLLOWERS: Followers = Followers {
    socket: true,
    ..Followers::NONE
};

/// Builds the `.glb` bytes for a config (no file written).
pub fn export_bytes(config: &ExportConfig) -> Result<(Vec<u8>, ExportSummary), CliError> {
    let rig = Rig::load(&config.avatar).map_err(|e| CliError::usage(e.to_string()))?;
    let order: Vec<usize> = (0..rig.fp_count()).collect();
    let AvatarDeformer { weights, lbs, .. } =
        avatar_deformer(&rig, &order, config.cluster, FOLLOWERS)
            .map_err(|e| CliError::usage(e.to_string()))?;
    let bytes = avatar_glb(&rig, &weights, &lbs)
        .map_err(|e| CliError::usage(format!("avatar rig {}: {e}", config.avatar.display())))?;
    let mut used = vec![false; rig.mesh.vertex_count()];
    for t in &rig.mesh.triangles {
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            t.iter().for_each(|&i| used[i as usize] = true);
        }
    }
    let summary = ExportSummary {
        vertices: rig.mesh.vertex_count(),
        unused_vertices: used.iter().filter(|u| !**u).count(),
        joints: rig.fp_count() + 1,
        bytes: bytes.len(),
    };
    Ok((bytes, summary))
}

/// Runs `facebridge export`.
pub fn run(config: ExportConfig, _globals: Globals) -> Result<(), CliError> {
    let (bytes, s) = export_bytes(&config)?;
    std::fs::write(&config.out, &bytes)
        .map_err(|e| CliError::runtime(format!("{}: {e}", config.out.display())))?;
    println!(
        "wrote {}: {} vertices, {} joints ({} feature points + root), {} bytes",
        config.out.display(),
        s.vertices,
        s.joints,
        s.joints - 1,
        s.bytes
    );
    if s.unused_vertices > 0 {
        tracing::warn!(
            "{} of the avatar's vertices belong to no triangle: importers that drop unused \
             vertices (Blender's) renumber the others, and mesh mode cannot address them there; \
             points mode is unaffected",
            s.unused_vertices
        );
    }
    Ok(())
}
