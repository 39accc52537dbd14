//! A bounding-volume hierarchy over the scene's primitives (binary, binned-SAH splits, flattened
//! depth-first), so that a ray tests O(log n) boxes instead of every
//! primitive. Traversal uses a fixed-size stack: no allocation per ray.

use nalgebra::Vector3;

use crate::geometry::{Aabb, Hit, Primitive};

/// Leaves hold at most this many primitives.
const LEAF_SIZE: usize = 4;
/// Traversal stack depth; a median-split tree over n primitives has depth ⌈log₂(n / LEAF_SIZE)⌉,
/// and the stack holds at most depth + 1 entries.
const STACK: usize = 64;

#[derive(Debug, Clone, PartialEq)]
struct Node {
    bounds: Aabb,
    /// Leaf: `count > 0`, primitives `order[first..first + count]`. Inner: `count == 0`, the left
    /// child is the next node, the right child is `first`.
    first: u32,
    count: u32,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Primitive indices in leaf order.
    order: Vec<u32>,
}

impl Bvh {
    pub fn build(prims: &[Primitive]) -> Self {
        let boxes: Vec<Aabb> = prims.iter().map(|p| p.shape.aabb()).collect();
        let mut order: Vec<u32> = (0..prims.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * prims.len() / LEAF_SIZE + 1);
        if !prims.is_empty() {
            build_rec(&boxes, &mut order, 0, prims.len(), &mut nodes, 0);
        }
        Self { nodes, order }
    }

    /// The nearest hit of `o + t·d` among `prims` (the slice the tree was built on).
    pub fn cast(&self, prims: &[Primitive], o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Hit> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv_d = Vector3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let mut best: Option<(f64, Vector3<f64>, [f64; 2], u32)> = None;
        let mut t_max = f64::INFINITY;
        // Stack of (node, entry t): children are pushed far one first, so the near one is
        // searched first and shrinks `t_max` for the other (front-to-back order).
        let mut stack = [(0u32, 0f64); STACK];
        let mut sp = 0usize;
        if let Some(t0) = self.nodes[0].bounds.ray_entry(o, &inv_d, t_max) {
            stack[0] = (0, t0);
            sp = 1;
        }
        while sp > 0 {
            sp -= 1;
            let (idx, entry) = stack[sp];
            if entry >= t_max {
                continue;
            }
            let node = &self.nodes[idx as usize];
            if node.count > 0 {
                for &pi in &self.order[node.first as usize..(node.first + node.count) as usize] {
                    if let Some((t, n, uv)) = prims[pi as usize].shape.intersect(o, d, t_max) {
                        t_max = t;
                        best = Some((t, n, uv, pi));
                    }
                }
                continue;
            }
            let (l, r) = (idx + 1, node.first);
            let tl = self.nodes[l as usize].bounds.ray_entry(o, &inv_d, t_max);
            let tr = self.nodes[r as usize].bounds.ray_entry(o, &inv_d, t_max);
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    let (near, far) = if a <= b { ((l, a), (r, b)) } else { ((r, b), (l, a)) };
                    stack[sp] = far;
                    stack[sp + 1] = near;
                    sp += 2;
                }
                (Some(a), None) => {
                    stack[sp] = (l, a);
                    sp += 1;
                }
                (None, Some(b)) => {
                    stack[sp] = (r, b);
                    sp += 1;
                }
                (None, None) => {}
            }
        }
        best.map(|(t, normal, uv, pi)| Hit {
            t,
            point: o + d * t,
            normal,
            uv,
            primitive: pi,
            material: prims[pi as usize].material,
        })
    }
}

/// Surface area of a box (the SAH's probability that a random ray hitting the parent hits it).
fn area(b: &Aabb) -> f64 {
    let e = (b.max - b.min).sup(&Vector3::zeros());
    2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
}

/// Number of centroid bins per axis for the SAH split search.
const BINS: usize = 16;

/// Builds the subtree of `order[lo..hi]`. The split is the binned surface-area heuristic
/// (Wald 2007, "On fast construction of SAH-based bounding volume hierarchies"): over 16 centroid
/// bins on each axis, minimise `A(left)·N(left) + A(right)·N(right)`. It matters for long scenes:
/// a median split along the street puts primitives of both sides in one leaf, whose box then
/// spans the corridor every ray runs along. Falls back to the median split on the longest
/// centroid axis when all centroids coincide in a bin.
fn build_rec(boxes: &[Aabb], order: &mut [u32], lo: usize, hi: usize, nodes: &mut Vec<Node>, depth: usize) -> usize {
    let bounds = order[lo..hi].iter().fold(Aabb::empty(), |b, &i| b.union(&boxes[i as usize]));
    let me = nodes.len();
    nodes.push(Node { bounds, first: lo as u32, count: (hi - lo) as u32 });
    let n = hi - lo;
    if n <= LEAF_SIZE || depth + 2 >= STACK {
        return me;
    }
    let cb = order[lo..hi].iter().fold(Aabb::empty(), |b, &i| {
        let c = boxes[i as usize].centroid();
        b.union(&Aabb { min: c, max: c })
    });
    let ext = cb.max - cb.min;
    // Best (cost, axis, bin boundary) over all axes.
    let mut best: Option<(f64, usize, usize)> = None;
    for axis in 0..3 {
        if ext[axis] <= 0.0 {
            continue;
        }
        let bin_of = |i: u32| -> usize {
            let c = boxes[i as usize].centroid()[axis];
            (((c - cb.min[axis]) / ext[axis] * BINS as f64) as usize).min(BINS - 1)
        };
        let mut bin_box = [Aabb::empty(); BINS];
        let mut bin_n = [0usize; BINS];
        for &i in &order[lo..hi] {
            let b = bin_of(i);
            bin_box[b] = bin_box[b].union(&boxes[i as usize]);
            bin_n[b] += 1;
        }
        // Sweep from the right: suffix areas and counts.
        let mut right_area = [0.0; BINS];
        let mut right_n = [0usize; BINS];
        let (mut acc, mut cnt) = (Aabb::empty(), 0usize);
        for b in (1..BINS).rev() {
            acc = acc.union(&bin_box[b]);
            cnt += bin_n[b];
            right_area[b] = area(&acc);
            right_n[b] = cnt;
        }
        let (mut acc, mut cnt) = (Aabb::empty(), 0usize);
        for b in 0..BINS - 1 {
            acc = acc.union(&bin_box[b]);
            cnt += bin_n[b];
            if cnt == 0 || right_n[b + 1] == 0 {
                continue;
            }
            let cost = area(&acc) * cnt as f64 + right_area[b + 1] * right_n[b + 1] as f64;
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, b + 1));
            }
        }
    }
    let mid = match best {
        Some((_, axis, boundary)) => {
            let bin_of = |i: u32| -> usize {
                let c = boxes[i as usize].centroid()[axis];
                (((c - cb.min[axis]) / ext[axis] * BINS as f64) as usize).min(BINS - 1)
            };
            // Stable partition (deterministic): left bins first, each side in index order.
            let (mut left, mut right): (Vec<u32>, Vec<u32>) =
                order[lo..hi].iter().partition(|&&i| bin_of(i) < boundary);
            left.sort_unstable();
            right.sort_unstable();
            let m = lo + left.len();
            order[lo..m].copy_from_slice(&left);
            order[m..hi].copy_from_slice(&right);
            m
        }
        None => {
            let axis = if ext.x >= ext.y && ext.x >= ext.z {
                0
            } else if ext.y >= ext.z {
                1
            } else {
                2
            };
            order[lo..hi].sort_by(|&a, &b| {
                let (ca, cb) = (boxes[a as usize].centroid()[axis], boxes[b as usize].centroid()[axis]);
                ca.total_cmp(&cb).then(a.cmp(&b))
            });
            (lo + hi) / 2
        }
    };
    build_rec(boxes, order, lo, mid, nodes, depth + 1);
    let right = build_rec(boxes, order, mid, hi, nodes, depth + 1);
    nodes[me].first = right as u32;
    nodes[me].count = 0;
    me
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Quad, Shape, Sphere};
    use rand::{Rng, SeedableRng};

    /// The BVH returns exactly the brute-force nearest hit.
    #[test]
    fn bvh_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut prims = Vec::new();
        for i in 0..200 {
            let c = Vector3::new(
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
            );
            let shape = if i % 2 == 0 {
                Shape::Sphere(Sphere { center: c, radius: rng.random_range(0.1..1.0) })
            } else {
                let u =
                    Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                        .normalize();
                let v = u.cross(&Vector3::new(0.3, 0.5, 0.7)).normalize();
                Shape::Quad(Quad { center: c, u, v, half_u: 1.0, half_v: 0.5 })
            };
            prims.push(Primitive { shape, material: 0 });
        }
        let bvh = Bvh::build(&prims);
        let mut hits = 0;
        for _ in 0..2000 {
            let o = Vector3::new(
                rng.random_range(-12.0..12.0),
                rng.random_range(-12.0..12.0),
                rng.random_range(-12.0..12.0),
            );
            let d = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let brute = prims
                .iter()
                .enumerate()
                .filter_map(|(i, p)| p.shape.intersect(&o, &d, f64::INFINITY).map(|h| (h.0, i as u32)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let got = bvh.cast(&prims, &o, &d).map(|h| (h.t, h.primitive));
            assert_eq!(brute, got);
            hits += got.is_some() as usize;
        }
        assert!(hits > 200, "the test should exercise hits, got {hits}");
    }
}
