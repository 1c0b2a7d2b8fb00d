//! Gap filling scored against the simulator's ground truth (`facebridge score --occlusion`):
//! filling occluded markers from their neighbours beats holding them, on the occluded points
//! and on the mesh the renderer shows, and the reported confidence is below 1 for them.

use std::path::Path;

use facebridge::rig::{Blendshapes, Rig};
use facebridge::score::gaps::{score_gaps, GapScoreConfig};

#[test]
fn filling_beats_holding_on_the_simulated_occlusions() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = Rig::load(&root.join("configs/rigs/ict.toml")).unwrap();
    let shapes = Blendshapes::load(&root.join("assets/ict_facekit/expressions.fbbs"))
        .unwrap()
        .to_metres();
    let report = score_gaps(
        &rig,
        &shapes,
        GapScoreConfig {
            occlusion: 0.1,
            seconds: 6.0,
            ..GapScoreConfig::default()
        },
    )
    .unwrap();
    let text = report.to_markdown();
    println!("{text}");
    assert!(report.occluded_pairs > 500, "{text}");
    let hold = report.policy("hold").unwrap();
    let fill = report.policy("fill").unwrap();
    assert!(
        fill.occluded_points.mean < 0.85 * hold.occluded_points.mean,
        "{text}"
    );
    // A blinking lid follows the other lid (its mirror partner) instead of staying open.
    assert!(
        fill.occluded_points.max < 0.7 * hold.occluded_points.max,
        "{text}"
    );
    assert!(fill.vertex_mean < hold.vertex_mean, "{text}");
    // The reference (everything visible) is the floor.
    assert!(report.reference_vertex_mean <= fill.vertex_mean, "{text}");
    assert!(
        fill.mean_confidence > 0.0 && fill.mean_confidence < 1.0,
        "{text}"
    );
}
