//! Synthetic scenes (gluemap-synth): depth maps agree with the GT model on every kind, the same
//! seed gives byte-identical scene folders, the folder reads back, and ray–primitive
//! intersections satisfy their surface equations.
//!
//! Depth consistency: for pairs of views (i, j) of each kind at 160×120, every 2nd pixel of i with
//! a depth is unprojected, projected into j, lifted again with j's (inverse-depth interpolated)
//! depth map and projected back into i (`gluemap_synth::consistency`); the median error must be
//! below 0.05 px, with at least 500 checked pixels per kind.

use std::collections::BTreeMap;
use std::path::Path;

use gluemap_core::scene::CameraModelId;
use gluemap_synth::consistency::{median, reprojection_errors, DepthView};
use gluemap_synth::geometry::{Cuboid, Cylinder, Disk, Quad, Shape, Sphere};
use gluemap_synth::{build_scene, npy, writer, SceneKind, SceneOptions, SynthError, SynthScene, ALL_SCENE_KINDS};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

/// Median reprojection error (px) and number of checked pixels over pairs (i, i + 1), (i, i + 2).
fn consistency(scene: &SynthScene, w: u32, h: u32) -> (f64, usize) {
    let ids = scene.image_ids();
    let depths: BTreeMap<u32, Vec<f32>> = ids.iter().map(|&id| (id, scene.render_depth(id, w, h))).collect();
    let view = |id: u32| DepthView {
        cam_from_world: scene.reconstruction.cam_from_world(id).unwrap(),
        depth: &depths[&id],
        width: w,
        height: h,
    };
    let mut errors = Vec::new();
    for (k, &i) in ids.iter().enumerate() {
        for &j in ids.iter().skip(k + 1).take(2) {
            errors.extend(reprojection_errors(scene.camera(), &view(i), &view(j), 2));
            errors.extend(reprojection_errors(scene.camera(), &view(j), &view(i), 2));
        }
    }
    let n = errors.len();
    (median(&mut errors).unwrap_or(f64::INFINITY), n)
}

#[test]
fn depth_maps_are_consistent_with_the_model_on_every_kind() {
    for kind in ALL_SCENE_KINDS {
        // Apartment: 16 images = 2 rooms of 8 views (45° apart), so neighbours overlap.
        let n = if kind == SceneKind::Apartment { 16 } else { 8 };
        let opts = SceneOptions { num_images: n, width: 160, height: 120, ..SceneOptions::new(kind) };
        let scene = build_scene(&opts).unwrap();
        let (med, checked) = consistency(&scene, 160, 120);
        eprintln!("{kind}: median reprojection error {med:.2e} px over {checked} pixels");
        assert!(checked >= 500, "{kind}: only {checked} pixels could be checked");
        assert!(med < 0.05, "{kind}: median reprojection error {med} px");
    }
}

#[test]
fn depth_maps_are_consistent_with_distorted_cameras_and_subsampled_grids() {
    for model in [CameraModelId::SimpleRadial, CameraModelId::OpenCv] {
        let opts = SceneOptions {
            num_images: 8,
            width: 320,
            height: 240,
            camera_model: model,
            radial_k1: -0.12,
            ..SceneOptions::new(SceneKind::Turntable)
        };
        let scene = build_scene(&opts).unwrap();
        // Depth on a half-resolution grid of the 320×240 camera.
        let (med, checked) = consistency(&scene, 160, 120);
        eprintln!("{model}: median reprojection error {med:.2e} px over {checked} pixels");
        assert!(checked >= 500 && med < 0.05, "{model}: median {med} px over {checked}");
    }
}

/// All files under `dir`, relative path → bytes.
fn read_tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_byte_identical_scene_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let opts = SceneOptions {
        num_images: 3,
        width: 96,
        height: 72,
        seed: 7,
        noise_sigma: 2.0,
        exposure_jitter: 0.3,
        blur_sigma: 0.5,
        camera_model: CameraModelId::SimpleRadial,
        ..SceneOptions::new(SceneKind::Courtyard)
    };
    let mut trees = Vec::new();
    for (k, o) in [opts.clone(), opts.clone(), SceneOptions { seed: 8, ..opts.clone() }].iter().enumerate() {
        let dir = tmp.path().join(format!("run{k}"));
        writer::write_scene(&build_scene(o).unwrap(), &dir, false, &mut |_| {}).unwrap();
        trees.push(read_tree(&dir));
    }
    // 3 images + 3 masks + 3 depth maps + 5 model files + scene.json.
    assert_eq!(trees[0].len(), 15, "{:?}", trees[0].keys().collect::<Vec<_>>());
    assert_eq!(trees[0], trees[1], "same seed, different bytes");
    assert_ne!(trees[0]["images/000001.png"], trees[2]["images/000001.png"], "another seed changes the images");
    assert!(!trees[0].keys().any(|k| k.ends_with(".tmp")));
}

#[test]
fn scene_folder_reads_back() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("scene");
    let opts = SceneOptions { num_images: 2, width: 80, height: 60, ..SceneOptions::new(SceneKind::Forward) };
    let scene = build_scene(&opts).unwrap();
    writer::write_scene(&scene, &dir, false, &mut |_| {}).unwrap();
    for image in scene.reconstruction.images.values() {
        let d = writer::read_depth(&dir, &image.name).unwrap();
        assert_eq!((d.height, d.width), (60, 80));
        assert_eq!(d.data, scene.render_depth(image.image_id, 80, 60));
        let mask = image::open(dir.join("masks").join(&image.name)).unwrap().to_luma8();
        for (m, z) in mask.as_raw().iter().zip(&d.data) {
            assert_eq!(*m == 255, *z > 0.0);
        }
        let rgb = image::open(dir.join("images").join(&image.name)).unwrap();
        assert_eq!((rgb.width(), rgb.height()), (80, 60));
        assert!(matches!(rgb, image::DynamicImage::ImageRgb8(_)));
    }
    let gt = gluemap_interop::model::read_model(&dir.join("gt")).unwrap();
    assert_eq!(gt.images.len(), 2);
    for id in scene.image_ids() {
        let (a, b) = (gt.cam_from_world(id).unwrap(), scene.reconstruction.cam_from_world(id).unwrap());
        assert!((a.translation - b.translation).norm() < 1e-12 && a.rotation.angle_to(&b.rotation) < 1e-12);
    }
    assert_eq!(gt.cameras[&1].params, scene.camera().params);
    // A non-empty folder is refused without `overwrite`, accepted with it.
    assert!(matches!(writer::write_scene(&scene, &dir, false, &mut |_| {}), Err(SynthError::OutputNotEmpty { .. })));
    writer::write_scene(&scene, &dir, true, &mut |_| {}).unwrap();
    // A corrupt depth map is a clear error naming the file.
    let bad = dir.join("depth").join("000000.png.npy");
    std::fs::write(&bad, b"\x93NUMPY garbage").unwrap();
    let e = npy::read_f32(&bad).unwrap_err().to_string();
    assert!(e.contains("000000.png.npy"), "{e}");
}

/// Implicit surface equation residual of a point on `shape`.
fn on_surface(shape: &Shape, p: &Vector3<f64>) -> f64 {
    match shape {
        Shape::Quad(q) => q.u.cross(&q.v).dot(&(p - q.center)).abs(),
        Shape::Disk(k) => k.u.cross(&k.v).dot(&(p - k.center)).abs(),
        Shape::Sphere(s) => ((p - s.center).norm() - s.radius).abs(),
        Shape::Cuboid(b) => {
            (0..3).map(|k| b.axes[k].dot(&(p - b.center)).abs() - b.half[k]).fold(f64::MIN, f64::max).abs()
        }
        Shape::Cylinder(c) => {
            let w = p - c.base;
            ((w - c.axis * c.axis.dot(&w)).norm() - c.radius).abs()
        }
    }
}

/// For random convex primitives and random surface points `p`, a ray from outside towards `p`
/// (entering the surface there) hits exactly `p` first, on the surface, with a unit normal
/// facing the ray; the same ray shifted off the primitive misses.
#[test]
fn ray_primitive_intersections_hit_the_aimed_surface_point() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let unit = |rng: &mut rand_chacha::ChaCha8Rng| {
        Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize()
    };
    for trial in 0..5000 {
        let c = Vector3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
        let a = unit(&mut rng);
        let b = a.cross(&unit(&mut rng)).normalize();
        let r = rng.random_range(0.2..3.0);
        let (shape, p, n_out) = match trial % 5 {
            0 => {
                let q = Quad { center: c, u: a, v: b, half_u: r, half_v: 0.5 * r };
                let (s, t) = (rng.random_range(-r..r), rng.random_range(-0.5 * r..0.5 * r));
                (Shape::Quad(q), c + a * s + b * t, a.cross(&b))
            }
            1 => {
                let k = Disk { center: c, u: a, v: b, radius: r };
                let (ang, rad) =
                    (rng.random_range(0.0..std::f64::consts::TAU), r * rng.random_range(0.0f64..1.0).sqrt());
                (Shape::Disk(k), c + (a * ang.cos() + b * ang.sin()) * rad, a.cross(&b))
            }
            2 => {
                let n = unit(&mut rng);
                (Shape::Sphere(Sphere { center: c, radius: r }), c + n * r, n)
            }
            3 => {
                let axes = [a, b, a.cross(&b)];
                let half = [rng.random_range(0.1..2.0), rng.random_range(0.1..2.0), rng.random_range(0.1..2.0)];
                let k = rng.random_range(0..3usize);
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let mut p = c + axes[k] * (sign * half[k]);
                for i in [(k + 1) % 3, (k + 2) % 3] {
                    p += axes[i] * rng.random_range(-half[i]..half[i]);
                }
                (Shape::Cuboid(Cuboid { center: c, axes, half }), p, axes[k] * sign)
            }
            _ => {
                let h = rng.random_range(0.5..4.0);
                let cyl = Cylinder { base: c, axis: a, ref_dir: b, radius: r, height: h };
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let radial = b * ang.cos() + a.cross(&b) * ang.sin();
                (Shape::Cylinder(cyl), c + a * rng.random_range(0.0..h) + radial * r, radial)
            }
        };
        // Quads and discs are two-sided: either side is "outside".
        let n_out = if trial % 2 == 0 && trial % 5 < 2 { -n_out } else { n_out };
        let mut d = unit(&mut rng);
        if d.dot(&n_out) > 0.0 {
            d = -d;
        }
        if d.dot(&n_out) > -0.05 {
            continue; // grazing: numerically ill-posed
        }
        let dist = rng.random_range(0.5..20.0);
        let scale = rng.random_range(0.1..10.0); // non-unit directions
        let o = p - d * dist;
        let (t, normal, _) =
            shape.intersect(&o, &(d * scale), f64::INFINITY).unwrap_or_else(|| panic!("trial {trial}: miss"));
        let hit = o + d * scale * t;
        assert!((hit - p).norm() < 1e-8 * (1.0 + dist), "trial {trial}: hit {hit:?} aimed {p:?}");
        assert!(on_surface(&shape, &hit) < 1e-9 * (1.0 + c.norm() + r));
        assert!((normal.norm() - 1.0).abs() < 1e-12 && normal.dot(&d) <= 0.0);
        // t_max before the hit: no intersection.
        assert!(shape.intersect(&o, &(d * scale), 0.999 * t).is_none());
        // Far to the side of the bounding box: a miss.
        let bb = shape.aabb();
        let away = bb.max + Vector3::repeat(1.0);
        assert!(shape.intersect(&away, &Vector3::repeat(1.0), f64::INFINITY).is_none());
    }
}
