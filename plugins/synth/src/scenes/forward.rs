//! `forward`: a forward-facing capture (LLFF-like, low parallax). A cluttered table-top scene
//! in front of a textured backdrop; the cameras sit on a small jittered grid in a plane and all
//! look at the same point, so the baselines are small compared with the depth.

use nalgebra::Vector3;
use rand::Rng;

use super::{look_at, rng, tex_seed, Builder, Lighting, SceneParts};
use crate::options::SceneOptions;
use crate::texture::Pattern;

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    let mut b = Builder::default();
    let backdrop = b.material(Pattern::Brick { size: [0.24, 0.075] }, [0.62, 0.36, 0.28], tex_seed(opts, 61));
    let floor = b.material(Pattern::Wood { width: 0.12 }, [0.6, 0.45, 0.3], tex_seed(opts, 62));
    b.quad(Vector3::new(0.0, 8.0, 3.0), Vector3::x(), Vector3::z(), 8.0, 3.0, backdrop);
    b.quad(Vector3::new(0.0, 4.0, 0.0), Vector3::x(), Vector3::y(), 8.0, 4.5, floor);
    let mut r = rng(opts, 1);
    let patterns = [
        Pattern::Poster,
        Pattern::Stone { scale: 0.2, contrast: 0.7 },
        Pattern::Brick { size: [0.12, 0.04] },
        Pattern::Wood { width: 0.04 },
    ];
    for k in 0..14 {
        let c = Vector3::new(r.random_range(-2.5..2.5), r.random_range(2.5..6.5), 0.0);
        let color = [r.random_range(0.3..0.9), r.random_range(0.3..0.9), r.random_range(0.3..0.9)];
        let m = b.material(patterns[k % patterns.len()], color, tex_seed(opts, 600 + k as u32));
        match k % 3 {
            0 => {
                let h = [r.random_range(0.15..0.4), r.random_range(0.15..0.4), r.random_range(0.2..0.7)];
                b.boxed(c + Vector3::new(0.0, 0.0, h[2]), r.random_range(-0.8..0.8), h, m);
            }
            1 => {
                let rad = r.random_range(0.15..0.4);
                b.sphere(c + Vector3::new(0.0, 0.0, rad), rad, m);
            }
            _ => b.cylinder(c, r.random_range(0.1..0.3), r.random_range(0.4..1.4), m),
        }
    }

    let mut r = rng(opts, 2);
    let n = opts.num_images;
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let target = Vector3::new(0.0, 5.0, 0.6);
    let cams_from_world = (0..n)
        .map(|i| {
            let (gi, gj) = (i % cols, i / cols);
            let x = -0.4 + 0.8 * (gi as f64 + 0.5) / cols as f64 + r.random_range(-0.03..0.03);
            let z = 1.2 + 0.25 - 0.5 * (gj as f64 + 0.5) / rows as f64 + r.random_range(-0.03..0.03);
            let c = Vector3::new(x, 0.0, z);
            let jitter = Vector3::new(r.random_range(-0.1..0.1), 0.0, r.random_range(-0.1..0.1));
            look_at(&c, &(target + jitter), &Vector3::z())
        })
        .collect();
    SceneParts {
        primitives: b.primitives,
        materials: b.materials,
        cams_from_world,
        symmetries: Vec::new(),
        lighting: Lighting::indoor(),
    }
}
