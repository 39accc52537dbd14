//! `<out>/report.html`: the run at a glance, one self-contained file (inline SVG, no script),
//! written beside `report.json` at the end of every run:
//!
//! * the counts and, with `[run] ground_truth`, the AUC and its curve over thresholds;
//! * per-stage wall time (bars; cached stages marked);
//! * the view graph: images as nodes, verified pairs as edges (width and opacity by inlier
//!   count), nodes coloured by output model (grey: in no model), each model's images at its
//!   cameras' positions seen from above, the images in no model on a ring;
//! * the largest model from above and from the side (points grey, cameras red with their
//!   viewing direction); "up" is the cameras' mean up axis (−y of COLMAP's camera frame);
//! * histograms of the reprojection error of every observation and of the track length;
//! * every image with its model, or the stage and the reason it was left out.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::path::Path;

use gluemap_core::scene::{CorrespondenceGraph, Reconstruction};
use nalgebra::Vector3;

use crate::error::PipelineError;
use crate::report::RunReport;
use crate::svg::{self, escape, Scatter, PALETTE};

/// Most points drawn per view, most edges drawn in the view graph (the strongest).
const MAX_POINTS: usize = 20_000;
const MAX_EDGES: usize = 6_000;

/// What the report shows besides `report.json`'s content.
pub struct HtmlInputs<'a> {
    pub report: &'a RunReport,
    /// The output models, largest first (`sparse/0, 1, …`).
    pub models: &'a [&'a Reconstruction],
    /// The verified pairs (after the view graph's filtering).
    pub graph: &'a CorrespondenceGraph,
    /// The ground truth, when `[run] ground_truth` is set.
    pub ground_truth: Option<&'a Reconstruction>,
}

/// Writes `path` (to a temporary name, then renamed).
pub fn write_report_html(path: &Path, inputs: &HtmlInputs<'_>) -> Result<(), PipelineError> {
    crate::cache::write_atomic(path, render(inputs).as_bytes())
}

/// The whole HTML document.
pub fn render(inputs: &HtmlInputs<'_>) -> String {
    let r = inputs.report;
    let mut html = String::from(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>gluemap run report</title><style>\
         body{font-family:sans-serif;margin:24px;color:#222}h2{margin-top:32px;border-bottom:1px solid #ccc}\
         table{border-collapse:collapse}td,th{padding:2px 10px;border-bottom:1px solid #eee;text-align:left;font-size:13px}\
         .row{display:flex;flex-wrap:wrap;gap:16px}.bad{color:#b00}</style></head><body>",
    );
    let _ = write!(html, "<h1>gluemap run report</h1>");
    html.push_str(&summary_table(inputs));
    if let Some(curve) = auc_curve(inputs) {
        html.push_str(&curve);
    }
    html.push_str("<h2>Stages</h2>");
    let bars: Vec<(String, f64, String)> = r
        .stages
        .iter()
        .map(|s| (s.name.to_string(), s.seconds, if s.cached { "(cached)".into() } else { String::new() }))
        .collect();
    html.push_str(&svg::bar_chart(&bars, "wall time per stage", "s"));
    html.push_str("<h2>View graph</h2><p>Images as nodes, verified pairs as edges; colour = output model (grey: in no model).</p>");
    html.push_str(&view_graph(inputs));
    if let Some(model) = inputs.models.first() {
        let _ = write!(
            html,
            "<h2>Largest model (sparse/0)</h2><p>{} images, {} points</p><div class=\"row\">",
            model.registered_image_ids().len(),
            model.points3d.len()
        );
        let (top, side) = model_views(model);
        html.push_str(&top);
        html.push_str(&side);
        html.push_str("</div>");
    }
    html.push_str("<h2>Observations</h2><div class=\"row\">");
    let (errors, lengths) = error_and_track_lengths(inputs.models);
    // Up to a little above the 99th percentile, in half pixels; the last bin holds the rest.
    let emax = ((percentile(&errors, 0.99) * 1.2 * 2.0).ceil() / 2.0).max(1.0);
    let xlabel = format!("pixels (last bin: ≥ {:.2})", emax * 39.0 / 40.0);
    html.push_str(&svg::histogram(&errors, (0.0, emax), 40, "reprojection error per observation", &xlabel));
    let lmax = lengths.iter().copied().fold(2.0, f64::max).min(40.0);
    let bins = (lmax as usize - 1).max(1);
    html.push_str(&svg::histogram(&lengths, (2.0, lmax + 1.0), bins, "track length", "images per point"));
    html.push_str("</div>");
    html.push_str(&image_table(inputs));
    html.push_str("</body></html>\n");
    html
}

fn summary_table(inputs: &HtmlInputs<'_>) -> String {
    let r = inputs.report;
    let c = &r.counts;
    let mut rows = vec![
        ("images with features", c.images.to_string()),
        ("candidate pairs", c.candidate_pairs.to_string()),
        ("verified pairs", c.verified_pairs.to_string()),
        ("stars", c.stars.to_string()),
        ("models", r.components.len().to_string()),
        ("registered images", r.registered().to_string()),
        ("points", r.components.iter().map(|c| c.points).sum::<usize>().to_string()),
        ("left out", r.left_out.len().to_string()),
        ("backend", r.backend.clone()),
        ("seed / threads", format!("{} / {}", r.seed, r.threads)),
        ("total time", format!("{:.1} s", r.total_seconds)),
    ];
    for (k, m) in r.components.iter().enumerate() {
        rows.push((
            "",
            format!(
                "sparse/{k}: {} images, {} points, mean track length {:.2}, mean reprojection error {:.3} px",
                m.registered, m.points, m.mean_track_length, m.mean_reprojection_error
            ),
        ));
    }
    if let Some(auc) = r.evaluation.get("auc").and_then(|a| a.as_object()) {
        let text: Vec<String> =
            auc.iter().map(|(t, v)| format!("AUC@{t}° {:.2}", v.as_f64().unwrap_or(f64::NAN))).collect();
        rows.push(("against the ground truth", text.join(", ")));
    }
    let mut s = String::from("<table>");
    for (k, v) in rows {
        let _ = write!(s, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(&v));
    }
    s.push_str("</table>");
    s
}

/// AUC (COLMAP's protocol) at 0.5° … 10°, when there is a ground truth.
fn auc_curve(inputs: &HtmlInputs<'_>) -> Option<String> {
    let gt = inputs.ground_truth?;
    let models: Vec<Reconstruction> = inputs.models.iter().map(|m| (*m).clone()).collect();
    let thresholds: Vec<f64> = (1..=20).map(|k| 0.5 * k as f64).collect();
    let eval =
        gluemap_core::eval::evaluate_components(gt, &models, gluemap_core::eval::Protocol::Colmap, &thresholds).ok()?;
    let pts: Vec<(f64, f64)> = eval.auc.clone();
    let mut s = String::from("<h2>Accuracy against the ground truth</h2>");
    let _ = write!(
        s,
        "<p>{} / {} images registered; relative-pose AUC over all pairs (COLMAP's benchmark: an unregistered image counts 180°).</p>",
        eval.registered, eval.total
    );
    s.push_str(&svg::line_chart(
        &[("AUC (colmap)".into(), pts, PALETTE[0])],
        (0.0, 10.0),
        (0.0, 100.0),
        "AUC of the relative-pose error",
        "threshold (degrees)",
        "AUC (%)",
    ));
    Some(s)
}

/// World up (the cameras' mean −y axis) and two horizontal axes (the dominant horizontal
/// direction of the camera centres, then up × it).
fn view_axes(model: &Reconstruction) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let poses: Vec<_> = model.registered_image_ids().into_iter().filter_map(|id| model.cam_from_world(id)).collect();
    let mut up = Vector3::zeros();
    for p in &poses {
        up -= p.rotation.inverse() * Vector3::y();
    }
    let up = up.try_normalize(1e-9).unwrap_or_else(Vector3::z);
    let centres: Vec<Vector3<f64>> = poses.iter().map(|p| p.center()).collect();
    let mean = centres.iter().sum::<Vector3<f64>>() / centres.len().max(1) as f64;
    let mut cov = nalgebra::Matrix3::zeros();
    for c in &centres {
        let d = (c - mean) - up * up.dot(&(c - mean));
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let k = eig.eigenvalues.imax();
    let mut e1: Vector3<f64> = eig.eigenvectors.column(k).into();
    e1 -= up * up.dot(&e1);
    let e1 = e1.try_normalize(1e-9).unwrap_or_else(|| up.cross(&Vector3::x()).normalize());
    let e2 = up.cross(&e1);
    (e1, e2, up)
}

/// Points within the 1st–99th percentile box of each axis, expanded by half its size (a few
/// far points would squash the picture), at most [`MAX_POINTS`].
fn drawable_points(model: &Reconstruction) -> Vec<Vector3<f64>> {
    let pts: Vec<Vector3<f64>> = model.points3d.values().map(|p| p.xyz).collect();
    if pts.is_empty() {
        return pts;
    }
    let mut lo = Vector3::zeros();
    let mut hi = Vector3::zeros();
    for k in 0..3 {
        let v: Vec<f64> = pts.iter().map(|p| p[k]).collect();
        let (a, b) = (percentile(&v, 0.01), percentile(&v, 0.99));
        lo[k] = a - 0.5 * (b - a);
        hi[k] = b + 0.5 * (b - a);
    }
    let step = (pts.len() / MAX_POINTS).max(1);
    pts.into_iter().step_by(step).filter(|p| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])).collect()
}

fn model_views(model: &Reconstruction) -> (String, String) {
    let (e1, e2, up) = view_axes(model);
    let points = drawable_points(model);
    let poses: Vec<_> = model.registered_image_ids().into_iter().filter_map(|id| model.cam_from_world(id)).collect();
    let centres: Vec<Vector3<f64>> = poses.iter().map(|p| p.center()).collect();
    let extent = centres
        .iter()
        .flat_map(|a| centres.iter().map(move |b| (a - b).norm()))
        .take(200_000)
        .fold(0.0, f64::max)
        .max(1e-6);
    let ticks: Vec<(Vector3<f64>, Vector3<f64>)> =
        poses.iter().map(|p| (p.center(), p.center() + p.rotation.inverse() * Vector3::z() * 0.06 * extent)).collect();
    let project = |a: &Vector3<f64>, b: &Vector3<f64>, x: &Vector3<f64>| (a.dot(x), b.dot(x));
    let view = |title: &str, ylabel: &str, b: &Vector3<f64>| {
        let pts: Vec<(f64, f64)> = points.iter().map(|x| project(&e1, b, x)).collect();
        let cams: Vec<((f64, f64), (f64, f64))> =
            ticks.iter().map(|(c, t)| (project(&e1, b, c), project(&e1, b, t))).collect();
        Scatter { title, xlabel: "horizontal", ylabel, points: &pts, cameras: &cams }.render(460.0)
    };
    (view("from above", "horizontal", &e2), view("from the side", "up", &up))
}

/// Node positions of the view graph in [0, 1]²: each model's images at their camera centres
/// from above, in a cell of a grid of cells; images in no model on a ring in the last cell.
fn view_graph(inputs: &HtmlInputs<'_>) -> String {
    let graph = inputs.graph;
    let mut model_of: HashMap<&str, usize> = HashMap::new();
    for (k, m) in inputs.models.iter().enumerate() {
        for id in m.registered_image_ids() {
            model_of.insert(m.images[&id].name.as_str(), k);
        }
    }
    let ids: Vec<u32> = graph.images.keys().copied().collect();
    let index: HashMap<u32, usize> = ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    let unplaced: Vec<usize> = ids
        .iter()
        .enumerate()
        .filter(|(_, id)| !model_of.contains_key(graph.images[id].name.as_str()))
        .map(|(k, _)| k)
        .collect();
    let cells = inputs.models.len() + usize::from(!unplaced.is_empty());
    let cols = (cells as f64).sqrt().ceil().max(1.0) as usize;
    let rows = cells.div_ceil(cols).max(1);
    let cell = |k: usize| {
        let (c, r) = (k % cols, k / cols);
        let w = 1.0 / cols as f64;
        let h = 1.0 / rows as f64;
        (c as f64 * w, 1.0 - (r + 1) as f64 * h, w, h)
    };
    let mut pos = vec![(0.5, 0.5); ids.len()];
    for (k, m) in inputs.models.iter().enumerate() {
        let (e1, e2, _) = view_axes(m);
        let by_name: HashMap<&str, (f64, f64)> = m
            .registered_image_ids()
            .into_iter()
            .filter_map(|id| {
                m.cam_from_world(id).map(|p| (m.images[&id].name.as_str(), (e1.dot(&p.center()), e2.dot(&p.center()))))
            })
            .collect();
        let (x0, x1, y0, y1) = by_name
            .values()
            .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(a, b, c, d), &(x, y)| {
                (a.min(x), b.max(x), c.min(y), d.max(y))
            });
        let span = (x1 - x0).max(y1 - y0).max(1e-9);
        let (cx, cy, w, h) = cell(k);
        let side = 0.85 * w.min(h);
        for (i, id) in ids.iter().enumerate() {
            if let Some(&(x, y)) = by_name.get(graph.images[id].name.as_str()) {
                let u = (x - (x0 + x1) / 2.0) / span;
                let v = (y - (y0 + y1) / 2.0) / span;
                pos[i] = (cx + w / 2.0 + u * side, cy + h / 2.0 + v * side);
            }
        }
    }
    if !unplaced.is_empty() {
        let (cx, cy, w, h) = cell(inputs.models.len());
        for (j, &i) in unplaced.iter().enumerate() {
            let a = std::f64::consts::TAU * j as f64 / unplaced.len() as f64;
            pos[i] = (cx + w / 2.0 + 0.4 * w.min(h) * a.cos(), cy + h / 2.0 + 0.4 * w.min(h) * a.sin());
        }
    }
    let colour = |i: usize| match model_of.get(graph.images[&ids[i]].name.as_str()) {
        Some(&k) => PALETTE[k % PALETTE.len()],
        None => "#999999",
    };
    let nodes: Vec<(f64, f64, &str)> = pos.iter().enumerate().map(|(i, &(x, y))| (x, y, colour(i))).collect();
    let mut pairs: Vec<(usize, usize, usize)> = graph
        .pairs
        .iter()
        .filter_map(|(p, g)| Some((*index.get(&p.first)?, *index.get(&p.second)?, g.inlier_matches.len())))
        .collect();
    pairs.sort_by(|a, b| b.2.cmp(&a.2));
    pairs.truncate(MAX_EDGES);
    let max = pairs.first().map(|p| p.2).unwrap_or(1).max(1) as f64;
    let edges: Vec<(usize, usize, f64)> = pairs.iter().map(|&(a, b, n)| (a, b, n as f64 / max)).collect();
    let title = format!(
        "{} images, {} verified pairs{}",
        ids.len(),
        graph.pairs.len(),
        if graph.pairs.len() > MAX_EDGES { format!(" ({MAX_EDGES} strongest drawn)") } else { String::new() }
    );
    svg::graph(&nodes, &edges, &title, 640.0)
}

/// The reprojection error of every observation of every model and every point's track length.
fn error_and_track_lengths(models: &[&Reconstruction]) -> (Vec<f64>, Vec<f64>) {
    let mut errors = Vec::new();
    let mut lengths = Vec::new();
    for m in models {
        let poses: BTreeMap<u32, _> =
            m.registered_image_ids().into_iter().filter_map(|id| Some((id, m.cam_from_world(id)?))).collect();
        for p in m.points3d.values() {
            lengths.push(p.track.len() as f64);
            for t in &p.track {
                let (Some(pose), Some(image)) = (poses.get(&t.image_id), m.images.get(&t.image_id)) else { continue };
                let Some(cam) = m.cameras.get(&image.camera_id) else { continue };
                let Some(obs) = image.points2d.get(t.point2d_idx as usize) else { continue };
                if let Some(px) = cam.img_from_cam(&pose.transform_point(&p.xyz)) {
                    errors.push((px - obs.xy).norm());
                }
            }
        }
    }
    (errors, lengths)
}

fn percentile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn image_table(inputs: &HtmlInputs<'_>) -> String {
    let mut rows: BTreeMap<String, (String, String, bool)> = BTreeMap::new();
    for img in inputs.graph.images.values() {
        rows.insert(img.name.clone(), ("in no model".into(), String::new(), false));
    }
    for l in &inputs.report.left_out {
        rows.insert(l.name.clone(), (format!("left out at {}", l.stage), l.reason.clone(), false));
    }
    for (k, m) in inputs.models.iter().enumerate() {
        for id in m.registered_image_ids() {
            rows.insert(m.images[&id].name.clone(), (format!("sparse/{k}"), String::new(), true));
        }
    }
    let registered = rows.values().filter(|r| r.2).count();
    let mut s = format!("<h2>Images</h2><p>{registered} of {} registered.</p>", rows.len());
    let table = |s: &mut String, ok: bool| {
        s.push_str("<table><tr><th>image</th><th>model / stage</th><th>reason</th></tr>");
        for (name, (status, reason, _)) in rows.iter().filter(|r| r.1 .2 == ok) {
            let class = if ok { "" } else { " class=\"bad\"" };
            let _ = write!(
                s,
                "<tr{class}><td>{}</td><td>{}</td><td>{}</td></tr>",
                escape(name),
                escape(status),
                escape(reason)
            );
        }
        s.push_str("</table>");
    };
    if registered < rows.len() {
        s.push_str("<h3>Not registered</h3>");
        table(&mut s, false);
    }
    let _ = write!(s, "<details><summary>registered images ({registered})</summary>");
    table(&mut s, true);
    s.push_str("</details>");
    s
}
