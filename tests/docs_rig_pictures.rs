//! The rig pictures in `docs/img/` (linked from docs/rigs.md) agree with the shipped rig files:
//! each is exactly what `examples/rig_svg.rs` draws from `configs/rigs/<name>.toml`, and it labels
//! the same feature points with the same stable (★) marks. The pictures once kept showing the old
//! 6 stable points after the stable set had grown to 8; this makes such a drift a test failure.

#[allow(dead_code)] // the example's `main` is not called here
#[path = "../examples/rig_svg.rs"]
mod rig_svg;

use std::path::Path;

use facebridge::rig::Rig;

const REGENERATE: &str = "regenerate with `cargo run --example rig_svg -- configs/rigs docs/img`";

fn load(name: &str) -> (Rig, String) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = Rig::load(&root.join(format!("configs/rigs/{name}.toml"))).unwrap();
    let picture = root.join(format!("docs/img/{name}.svg"));
    let svg =
        std::fs::read_to_string(&picture).unwrap_or_else(|e| panic!("{}: {e}", picture.display()));
    (rig, svg)
}

/// The feature-point labels of a picture in drawing order: name and whether it is marked ★.
/// The first `<text>` is the title, the others are one label per feature point.
fn labels(svg: &str) -> Vec<(String, bool)> {
    let mut texts: Vec<&str> = svg
        .split("</text>")
        .filter_map(|piece| piece.rsplit_once('>').map(|(_, content)| content))
        .collect();
    texts.pop(); // what follows the last `</text>`
    texts
        .into_iter()
        .skip(1)
        .map(|t| match t.strip_suffix(" ★") {
            Some(name) => (name.to_string(), true),
            None => (t.to_string(), false),
        })
        .collect()
}

#[test]
fn pictures_mark_the_stable_points_of_the_rig_files() {
    for name in rig_svg::RIGS {
        let (rig, svg) = load(name);
        let expected: Vec<(String, bool)> = rig
            .feature_points
            .iter()
            .map(|fp| (fp.name.clone(), fp.stable))
            .collect();
        let shown = labels(&svg);
        assert_eq!(shown.len(), 33, "{name}: {shown:?}");
        assert_eq!(
            shown, expected,
            "docs/img/{name}.svg: feature points or stable marks differ from configs/rigs/{name}.toml; {REGENERATE}"
        );
        let stable = shown.iter().filter(|(_, s)| *s).count();
        assert_eq!(stable, rig.stable.len(), "{name}");
        assert!(
            svg.contains(&format!("({stable} stable, ★)")),
            "docs/img/{name}.svg: title does not say {stable} stable; {REGENERATE}"
        );
    }
}

#[test]
fn pictures_are_what_the_generator_draws_from_the_rig_files() {
    for name in rig_svg::RIGS {
        let (rig, svg) = load(name);
        assert!(
            svg == rig_svg::svg(&rig),
            "docs/img/{name}.svg differs from what configs/rigs/{name}.toml gives; {REGENERATE}"
        );
    }
}
