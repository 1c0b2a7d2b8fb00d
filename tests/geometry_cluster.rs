//! Feature-point clusters and LBS on synthetic meshes: weight invariants and the "two lips" case.

use facebridge::deform::{
    cluster, ClusterError, ClusterInput, ClusterOptions, ClusterVariant, Falloff, Lbs, RegionReach,
};
use facebridge::rig::{Mesh, Tags};
use glam::Vec3;

const COLS: usize = 31; // x from -30 mm to +30 mm, 2 mm apart
const ROWS: usize = 13; // y from -12 mm to +12 mm, 2 mm apart

fn vid(c: usize, r: usize) -> u32 {
    (r * COLS + c) as u32
}

/// A "mouth": a grid whose middle rows are cut open between the corners when `gap` is set. Rows
/// above the middle are the upper lip, rows below the lower lip.
fn mouth(gap: bool) -> Mesh {
    let mut positions = Vec::new();
    for r in 0..ROWS {
        for c in 0..COLS {
            positions.push(Vec3::new(
                (c as f32 - 15.0) * 0.002,
                (r as f32 - 6.0) * 0.002,
                0.0,
            ));
        }
    }
    let mut triangles = Vec::new();
    for r in 0..ROWS - 1 {
        for c in 0..COLS - 1 {
            // The opening: the quads between rows 5 and 7, except the two corner columns.
            if gap && (r == 5 || r == 6) && c > 0 && c < COLS - 2 {
                continue;
            }
            triangles.push([vid(c, r), vid(c + 1, r), vid(c + 1, r + 1)]);
            triangles.push([vid(c, r), vid(c + 1, r + 1), vid(c, r + 1)]);
        }
    }
    Mesh {
        positions,
        triangles,
    }
}

/// Feature points: upper-lip centre, lower-lip centre, left and right corners.
fn fps() -> Vec<u32> {
    vec![vid(15, 8), vid(15, 4), vid(0, 6), vid(COLS - 1, 6)]
}

fn tags() -> (Vec<Tags>, Vec<Tags>) {
    let vt = (0..ROWS * COLS)
        .map(|i| match i / COLS {
            r if r > 6 => Tags::UPPER_LIP,
            r if r < 6 => Tags::LOWER_LIP,
            _ => Tags::NONE,
        })
        .collect();
    (
        vt,
        vec![Tags::UPPER_LIP, Tags::LOWER_LIP, Tags::NONE, Tags::NONE],
    )
}

/// How far the lower-lip centre row moves when only the upper lip's feature point drops 5 mm.
fn lower_lip_motion(mesh: &Mesh, variant: ClusterVariant, falloff: Falloff) -> f32 {
    let mask: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    let (vt, ft) = tags();
    let fpv = fps();
    let w = cluster(
        ClusterInput {
            mesh,
            fp_vertices: &fpv,
            mask: &mask,
            vertex_tags: &vt,
            fp_tags: &ft,
            stable: &[],
        },
        ClusterOptions {
            variant,
            k: 4,
            falloff,
            reach: RegionReach::UNIFORM,
            shepard_power: 2.0,
            smoothing: 0.0,
            first_order: 0.0,
            stable_share: 1.0,
        },
    )
    .unwrap();
    let lbs = Lbs::new(&mesh.positions, &w).unwrap();
    let d = [
        Vec3::new(0.0, -0.005, 0.0),
        Vec3::ZERO,
        Vec3::ZERO,
        Vec3::ZERO,
    ];
    let mut out = vec![Vec3::ZERO; mesh.positions.len()];
    lbs.deform_into(&d, &mut out).unwrap();
    // The upper lip's own vertex follows its marker fully.
    assert!((out[fpv[0] as usize] - mesh.positions[fpv[0] as usize] - d[0]).length() < 1e-6);
    (0..6)
        .flat_map(|r| (10..21).map(move |c| vid(c, r)))
        .map(|v| (out[v as usize] - mesh.positions[v as usize]).length())
        .fold(0.0, f32::max)
}

#[test]
fn geodesic_keeps_the_lips_apart_where_euclidean_glues_them() {
    let mesh = mouth(true);
    let compact = Falloff::Compact { radius_scale: 1.5 };
    let euclid = lower_lip_motion(&mesh, ClusterVariant::Paper, compact);
    let geo = lower_lip_motion(&mesh, ClusterVariant::Geodesic, compact);
    let regions = lower_lip_motion(&mesh, ClusterVariant::GeodesicRegions, compact);
    assert!(
        euclid > 5e-4,
        "euclidean should glue the lips, moved {euclid}"
    );
    assert_eq!(geo, 0.0);
    assert_eq!(regions, 0.0);
}

#[test]
fn region_tags_stop_influence_where_geometry_alone_does_not() {
    let mesh = mouth(false); // closed mouth: geodesic and Euclidean nearly agree
    let compact = Falloff::Compact { radius_scale: 1.5 };
    let geo = lower_lip_motion(&mesh, ClusterVariant::Geodesic, compact);
    let regions = lower_lip_motion(&mesh, ClusterVariant::GeodesicRegions, compact);
    assert!(
        geo > 1e-3,
        "without tags the upper lip drags the lower: {geo}"
    );
    assert_eq!(regions, 0.0);
    // Under the paper's partition of unity the tags still cut the influence.
    assert_eq!(
        lower_lip_motion(&mesh, ClusterVariant::GeodesicRegions, Falloff::Partition),
        0.0
    );
}

#[test]
fn weights_are_sparse_bounded_and_sum_to_one_under_partition() {
    let mesh = mouth(true);
    // Mask: everything but the first two columns and the vertices floating in the opening.
    let mask: Vec<u32> = (0..mesh.positions.len() as u32)
        .filter(|v| {
            let (r, c) = (*v as usize / COLS, *v as usize % COLS);
            c >= 2 && !(r == 6 && (2..=28).contains(&c))
        })
        .collect();
    let fpv = vec![vid(15, 8), vid(15, 4), vid(5, 4), vid(25, 8), vid(10, 10)];
    for variant in ClusterVariant::ALL {
        for falloff in [
            Falloff::Partition,
            Falloff::Compact { radius_scale: 1.0 },
            Falloff::Normalised { radius_scale: 1.5 },
            Falloff::NormalisedMean { radius_scale: 1.5 },
            Falloff::Relative { radius_scale: 1.5 },
        ] {
            for k in [1, 3, 5] {
                let w = cluster(
                    ClusterInput {
                        mesh: &mesh,
                        fp_vertices: &fpv,
                        mask: &mask,
                        vertex_tags: &[],
                        fp_tags: &[],
                        stable: &[],
                    },
                    ClusterOptions {
                        variant,
                        k,
                        falloff,
                        reach: RegionReach::UNIFORM,
                        shepard_power: 2.0,
                        smoothing: 0.0,
                        first_order: 0.0,
                        stable_share: 1.0,
                    },
                )
                .unwrap();
                assert_eq!(w.k(), k);
                assert_eq!(w.indices().len(), mask.len() * k);
                assert_eq!(w.weights().len(), mask.len() * k);
                assert!(w.weights().iter().all(|x| (0.0..=1.0).contains(x)));
                assert!(w.indices().iter().all(|&i| (i as usize) < fpv.len()));
                for v in 0..mesh.positions.len() as u32 {
                    let slots = w.of_vertex(v);
                    if !mask.contains(&v) {
                        assert!(slots.is_none(), "vertex {v} outside the mask has weights");
                        continue;
                    }
                    let (_, ws) = slots.unwrap();
                    let sum: f32 = ws.iter().sum();
                    match falloff {
                        // The paper's partition of unity, and the per-vertex reading of the
                        // reference: every mask vertex moves fully.
                        Falloff::Partition | Falloff::Relative { .. } => {
                            assert!(
                                (sum - 1.0).abs() < 1e-5,
                                "{variant:?} k={k} v={v}: Σw = {sum}"
                            )
                        }
                        Falloff::Compact { .. } => assert!(sum <= 1.0 + 1e-5),
                        // The reference setting (and its per-point reading): Σw = 1 wherever a
                        // support reaches.
                        Falloff::Normalised { .. } | Falloff::NormalisedMean { .. } => assert!(
                            sum == 0.0 || (sum - 1.0).abs() < 1e-5,
                            "{variant:?} k={k} v={v}: Σw = {sum}"
                        ),
                    }
                }
                if matches!(
                    falloff,
                    Falloff::Normalised { .. } | Falloff::NormalisedMean { .. }
                ) {
                    // Normalised over every support that reaches it, a feature point's own
                    // vertex is not its alone; but it is its largest share.
                    for (fp, &v) in fpv.iter().enumerate() {
                        let (idx, ws) = w.of_vertex(v).unwrap();
                        let best = idx.iter().zip(ws).max_by(|a, b| a.1.total_cmp(b.1));
                        assert_eq!(
                            best.map(|(i, _)| *i as usize),
                            Some(fp),
                            "{variant:?} k={k}"
                        );
                    }
                    continue;
                }
                // Each feature point's own vertex belongs to it alone.
                for (fp, &v) in fpv.iter().enumerate() {
                    let (idx, ws) = w.of_vertex(v).unwrap();
                    let own: f32 = idx
                        .iter()
                        .zip(ws)
                        .filter(|(i, _)| **i as usize == fp)
                        .map(|(_, w)| *w)
                        .sum();
                    assert!(
                        (own - 1.0).abs() < 1e-5,
                        "{variant:?} {falloff:?} fp {fp}: {own}"
                    );
                }
            }
        }
    }
}

#[test]
fn compact_falloff_leaves_far_vertices_still() {
    let mesh = mouth(true);
    let mask: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    let fpv = vec![vid(15, 8), vid(17, 8)];
    let w = cluster(
        ClusterInput {
            mesh: &mesh,
            fp_vertices: &fpv,
            mask: &mask,
            vertex_tags: &[],
            fp_tags: &[],
            stable: &[],
        },
        ClusterOptions {
            variant: ClusterVariant::Paper,
            k: 2,
            falloff: Falloff::Compact { radius_scale: 1.5 },
            reach: RegionReach::UNIFORM,
            shepard_power: 2.0,
            smoothing: 0.0,
            first_order: 0.0,
            stable_share: 1.0,
        },
    )
    .unwrap();
    let (_, far) = w.of_vertex(vid(0, 0)).unwrap();
    assert!(far.iter().all(|&x| x == 0.0));
    let (_, mid) = w.of_vertex(vid(16, 8)).unwrap();
    assert!((mid.iter().sum::<f32>() - 1.0).abs() < 1e-5);
}

#[test]
fn bad_inputs_name_what_is_wrong() {
    let mesh = mouth(true);
    let mask: Vec<u32> = (0..10).collect();
    let run = |fpv: &[u32], mask: &[u32], variant, k| {
        cluster(
            ClusterInput {
                mesh: &mesh,
                fp_vertices: fpv,
                mask,
                vertex_tags: &[],
                fp_tags: &[],
                stable: &[],
            },
            ClusterOptions {
                variant,
                k,
                falloff: Falloff::Partition,
                reach: RegionReach::UNIFORM,
                shepard_power: 2.0,
                smoothing: 0.0,
                first_order: 0.0,
                stable_share: 1.0,
            },
        )
    };
    assert_eq!(
        run(&[1, 2], &mask, ClusterVariant::Paper, 3).unwrap_err(),
        ClusterError::BadK {
            k: 3,
            feature_points: 2
        }
    );
    assert_eq!(
        run(&[1, 1], &mask, ClusterVariant::Paper, 1).unwrap_err(),
        ClusterError::DuplicateFeaturePoint { a: 0, b: 1 }
    );
    assert_eq!(
        run(&[1, 99], &mask, ClusterVariant::Geodesic, 1).unwrap_err(),
        ClusterError::FeaturePointNotInMask { fp: 1, vertex: 99 }
    );
    assert_eq!(
        run(&[1, 100_000], &mask, ClusterVariant::Paper, 1).unwrap_err(),
        ClusterError::FeaturePointOutOfRange {
            fp: 1,
            vertex: 100_000
        }
    );
    assert_eq!(
        run(&[1, 2], &[3, 2], ClusterVariant::Paper, 1).unwrap_err(),
        ClusterError::MaskNotSorted { at: 1 }
    );
    let err = cluster(
        ClusterInput {
            mesh: &mesh,
            fp_vertices: &[1, 2],
            mask: &mask,
            vertex_tags: &[Tags::NONE; 3],
            fp_tags: &[],
            stable: &[],
        },
        ClusterOptions {
            k: 2,
            ..ClusterOptions::default()
        },
    )
    .unwrap_err();
    assert_eq!(
        err,
        ClusterError::TagCount {
            per_vertex: true,
            expected: ROWS * COLS,
            got: 3
        }
    );
}
