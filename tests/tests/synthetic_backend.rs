//! The simulated feedforward backend (`gluemap-synthetic`) on the synthetic scenes of
//! `gluemap-synth`: the scene-folder source equals the analytic one, exact depth is consistent
//! with the star poses (gluemap-synth's reprojection check), Doppelganger confusion places a
//! member at a pose that sees the same image, and the plugin is created by name from a config.

use std::sync::Arc;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::pipeline::stages::Star;
use gluemap_core::plugin::{LocalReconstructorArgs, PluginKind, PluginRegistry};
use gluemap_synth::consistency::{median, reprojection_errors, DepthView};
use gluemap_synth::{build_scene, writer, SceneKind, SceneOptions, SynthScene};
use gluemap_synthetic::{
    AnalyticSource, FolderSource, GroundTruthSource, Preset, SyntheticBackend, SyntheticBackendOptions,
};
use nalgebra::{Vector2, Vector3};

fn scene(kind: SceneKind, n: usize, w: u32, h: u32) -> SynthScene {
    build_scene(&SceneOptions { num_images: n, width: w, height: h, seed: 3, ..SceneOptions::new(kind) }).unwrap()
}

#[test]
fn folder_source_equals_analytic_source() {
    // 48 × 36 images: the 16 × 12 depth-hint grid then samples pixel centres exactly, so even the
    // overlap weights agree bit for bit.
    // The folder is what `gluemap synth` writes (gluemap-synth's writer); the courtyard's
    // symmetries come back through DIR/scene.json, so Doppelganger draws agree too.
    let s = scene(SceneKind::Courtyard, 12, 48, 36);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    writer::write_scene(&s, &out, false, &mut |_| {}).unwrap();
    let folder_source = FolderSource::open(&out).unwrap();
    assert_eq!(folder_source.symmetries(), &s.symmetries[..]);
    let mut o = SyntheticBackendOptions::from_preset(Preset::Pi3Like, 7);
    o.depth_max_side = 48;
    o.noise.doppelganger_fraction = 0.5;
    let analytic = SyntheticBackend::new(Arc::new(AnalyticSource { scene: s }), o).unwrap();
    let folder = SyntheticBackend::new(Arc::new(folder_source), o).unwrap();
    let stars = analytic.stars(5, 0.05);
    assert_eq!(stars, folder.stars(5, 0.05));
    assert!(!stars.is_empty());
    let mut confused = 0;
    for star in &stars {
        let a = analytic.simulate(star).unwrap();
        let f = folder.simulate(star).unwrap();
        for (ma, mf) in a.reconstruction.members.iter().zip(&f.reconstruction.members) {
            assert_eq!(ma.cam_from_star, mf.cam_from_star, "pose of {}", ma.image_id);
            assert_eq!(ma.focal_length, mf.focal_length);
            assert_eq!(ma.overlap, mf.overlap, "overlap of {}", ma.image_id);
            let (da, df) = (ma.depth.as_ref().unwrap(), mf.depth.as_ref().unwrap());
            let diff = da.depth.iter().zip(&df.depth).filter(|(x, y)| x != y).count();
            assert_eq!(
                diff,
                0,
                "depth of {}: {diff} pixels differ, e.g. {:?}",
                ma.image_id,
                da.depth.iter().zip(&df.depth).find(|(x, y)| x != y)
            );
        }
        assert_eq!(a, f);
        confused += a.doppelgangers.len();
    }
    assert!(confused > 0);
    // A missing depth map is an error naming the file.
    let name = &analytic.source().reconstruction().images[&stars[0].members[1]].name;
    std::fs::remove_file(out.join("depth").join(format!("{name}.npy"))).unwrap();
    let err = folder.simulate(&stars[0]).unwrap_err().to_string();
    assert!(err.contains(name.trim_end_matches(".png")), "{err}");
}

#[test]
fn exact_depth_is_consistent_with_star_poses_on_every_kind() {
    for kind in [SceneKind::Courtyard, SceneKind::Room, SceneKind::Street] {
        let s = scene(kind, 12, 96, 72);
        let camera = s.camera().clone();
        let mut o = SyntheticBackendOptions::from_preset(Preset::Exact, 1);
        o.depth_max_side = 96;
        let b = SyntheticBackend::new(Arc::new(AnalyticSource { scene: s }), o).unwrap();
        let star = &b.stars(4, 0.05)[0];
        let sim = b.simulate(star).unwrap();
        let m = &sim.reconstruction.members;
        let view = |k: usize| {
            let d = m[k].depth.as_ref().unwrap();
            DepthView { cam_from_world: m[k].cam_from_star, depth: &d.depth, width: d.width, height: d.height }
        };
        let mut errors = reprojection_errors(&camera, &view(0), &view(1), 1);
        assert!(errors.len() > 50, "{kind}: {} consistent pixels", errors.len());
        let med = median(&mut errors).unwrap();
        assert!(med < 0.05, "{kind}: median reprojection error {med} px");
    }
}

#[test]
fn doppelganger_twin_sees_the_same_scene() {
    let s = scene(SceneKind::Courtyard, 16, 64, 48);
    assert!(!s.symmetries.is_empty());
    let mut o = SyntheticBackendOptions::from_preset(Preset::Exact, 2);
    o.noise.doppelganger_fraction = 1.0;
    o.depth_max_side = 0;
    let b = SyntheticBackend::new(Arc::new(AnalyticSource { scene: s.clone() }), o).unwrap();
    let gt = &s.reconstruction;
    let star = &b.stars(4, 0.05)[0];
    let sim = b.simulate(star).unwrap();
    assert_eq!(sim.doppelgangers.len(), star.members.len() - 1);
    let centre = gt.cam_from_world(star.members[0]).unwrap();
    for (k, &(id, sym)) in sim.doppelgangers.iter().enumerate() {
        let member = &sim.reconstruction.members[k + 1];
        assert_eq!(member.image_id, id);
        // The member is placed at T_j ∘ S⁻¹ (GT units × the star scale) …
        let truth = gt.cam_from_world(id).unwrap();
        let twin = truth * s.symmetries[sym].inverse();
        let want = twin * centre.inverse();
        assert!(member.cam_from_star.rotation.angle_to(&want.rotation) < 1e-9);
        assert!((member.cam_from_star.translation - want.translation * sim.scale).norm() < 1e-9 * sim.scale.max(1.0));
        // … a camera that sees exactly what the member sees (ray-cast depth of both agree).
        let cam = s.camera();
        for (x, y) in [(10.5, 10.5), (32.0, 24.0), (50.5, 40.5)] {
            let n = cam.cam_from_img(&Vector2::new(x, y)).unwrap();
            let ray = |p: &gluemap_core::scene::Rigid3| p.rotation.inverse() * Vector3::new(n.x, n.y, 1.0);
            let h1 = s.cast_ray(&truth.center(), &ray(&truth)).map(|h| h.t);
            let h2 = s.cast_ray(&twin.center(), &ray(&twin)).map(|h| h.t);
            match (h1, h2) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-6 * a.max(1.0), "{a} vs {b}"),
                (a, b) => assert_eq!(a.is_some(), b.is_some()),
            }
        }
    }
}

#[test]
fn synthetic_backend_is_created_by_name_from_a_config() {
    gluemap_synthetic::register_builtin();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pipeline.toml");
    std::fs::write(
        &path,
        "[run]\nseed = 4\n[local]\nbackend = \"synthetic\"\n[local.options]\npreset = \"exact\"\nkind = \"turntable\"\nnum_images = 10\nwidth = 64\nheight = 48\ndepth_max_side = 32\n",
    )
    .unwrap();
    let cfg = PipelineConfig::load(&path, &[]).unwrap();
    let reg = PluginRegistry::new();
    assert!(reg.list().iter().any(|p| p.kind == PluginKind::LocalReconstructor && p.name == "synthetic"));
    let args = LocalReconstructorArgs {
        options: &cfg.local.options,
        base_dir: &cfg.base_dir,
        seed: cfg.run.seed,
        correspondences: None,
        images_dir: None,
    };
    let backend = reg.create_local_reconstructor(&cfg.local.backend, &args).unwrap();
    assert_eq!(backend.name(), "synthetic");
    let out = backend.reconstruct(&Star { members: vec![1, 2, 3] }).unwrap();
    assert_eq!(out.members.len(), 3);
    assert_eq!(out.members[0].depth.as_ref().unwrap().width, 32);

    // Refusals name the problem.
    let mut bad = cfg.local.options.clone();
    bad.insert("colour".into(), toml::Value::String("blue".into()));
    let Err(err) = reg.create_local_reconstructor("synthetic", &LocalReconstructorArgs { options: &bad, ..args })
    else {
        panic!("bad options accepted")
    };
    assert!(err.to_string().contains("colour"), "{err}");
    let mut bad = toml::Table::new();
    bad.insert("scene".into(), toml::Value::String("no/such/folder".into()));
    let Err(err) = reg.create_local_reconstructor("synthetic", &LocalReconstructorArgs { options: &bad, ..args })
    else {
        panic!("bad options accepted")
    };
    assert!(err.to_string().contains("no/such/folder"), "{err}");
}
