//! Seeded k-means (k-means++ initialisation, Arthur & Vassilvitskii 2007; Lloyd iterations),
//! parallel and deterministic: partial sums are taken over fixed chunks and combined in order,
//! so results do not depend on the number of threads.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Points per parallel chunk (fixed, for thread-count independent results).
const CHUNK: usize = 4096;

#[derive(Debug, Clone, PartialEq)]
pub struct KMeansOptions {
    pub num_clusters: usize,
    pub iterations: usize,
    pub seed: u64,
}

/// `Σ a_i b_i` with 8 independent accumulators (vectorises; fixed summation order).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Cluster centres (`k × dim`, row-major) and their squared norms, with nearest-centre queries.
#[derive(Debug, Clone, PartialEq)]
pub struct Centroids {
    pub dim: usize,
    pub centers: Vec<f32>,
    pub sq_norms: Vec<f32>,
}

impl Centroids {
    pub fn new(dim: usize, centers: Vec<f32>) -> Self {
        let sq_norms = centers.chunks_exact(dim).map(|c| dot(c, c)).collect();
        Self { dim, centers, sq_norms }
    }

    pub fn len(&self) -> usize {
        self.sq_norms.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sq_norms.is_empty()
    }

    pub fn center(&self, k: usize) -> &[f32] {
        &self.centers[k * self.dim..(k + 1) * self.dim]
    }

    /// Index of the nearest centre: `argmin ‖c‖² − 2 x·c` (lowest index on ties).
    pub fn nearest(&self, x: &[f32]) -> usize {
        let mut best = (f32::INFINITY, 0);
        for (k, c) in self.centers.chunks_exact(self.dim).enumerate() {
            let d = self.sq_norms[k] - 2.0 * dot(x, c);
            if d < best.0 {
                best = (d, k);
            }
        }
        best.1
    }
}

fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Clusters `points` (`n × dim`, row-major). Uses `min(num_clusters, n)` clusters; `n` must be > 0.
pub fn kmeans(points: &[f32], dim: usize, options: &KMeansOptions) -> Centroids {
    let n = points.len() / dim;
    assert!(n > 0 && dim > 0, "k-means needs points");
    let k = options.num_clusters.clamp(1, n);
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let point = |i: usize| &points[i * dim..(i + 1) * dim];

    // k-means++: each next centre drawn with probability ∝ squared distance to the nearest one.
    let mut centers: Vec<f32> = point(rng.random_range(0..n)).to_vec();
    let mut min_d2: Vec<f32> = (0..n).into_par_iter().map(|i| sq_dist(point(i), &centers[..dim])).collect();
    while centers.len() < k * dim {
        let total: f64 = min_d2.iter().map(|&d| d as f64).sum();
        let next = if total > 0.0 {
            let mut target = rng.random::<f64>() * total;
            let mut chosen = n - 1;
            for (i, &d) in min_d2.iter().enumerate() {
                target -= d as f64;
                if target < 0.0 {
                    chosen = i;
                    break;
                }
            }
            chosen
        } else {
            rng.random_range(0..n)
        };
        let c = point(next).to_vec();
        min_d2.par_iter_mut().enumerate().for_each(|(i, d)| *d = d.min(sq_dist(point(i), &c)));
        centers.extend_from_slice(&c);
    }

    let mut centroids = Centroids::new(dim, centers);
    for _ in 0..options.iterations {
        // Assignment and per-chunk partial sums, combined in chunk order (deterministic).
        let partials: Vec<(Vec<f64>, Vec<usize>)> = points
            .par_chunks(CHUNK * dim)
            .map(|chunk| {
                let mut sums = vec![0f64; k * dim];
                let mut counts = vec![0usize; k];
                for x in chunk.chunks_exact(dim) {
                    let c = centroids.nearest(x);
                    counts[c] += 1;
                    for (s, &v) in sums[c * dim..(c + 1) * dim].iter_mut().zip(x) {
                        *s += v as f64;
                    }
                }
                (sums, counts)
            })
            .collect();
        let mut sums = vec![0f64; k * dim];
        let mut counts = vec![0usize; k];
        for (s, c) in &partials {
            sums.iter_mut().zip(s).for_each(|(a, b)| *a += b);
            counts.iter_mut().zip(c).for_each(|(a, b)| *a += b);
        }
        let mut centers = centroids.centers.clone();
        for c in 0..k {
            if counts[c] == 0 {
                // An empty cluster restarts at a random point (seeded).
                centers[c * dim..(c + 1) * dim].copy_from_slice(point(rng.random_range(0..n)));
            } else {
                for d in 0..dim {
                    centers[c * dim + d] = (sums[c * dim + d] / counts[c] as f64) as f32;
                }
            }
        }
        centroids = Centroids::new(dim, centers);
    }
    centroids
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_separated_clusters_deterministically() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let truth = [[0.0f32, 0.0], [10.0, 0.0], [0.0, 10.0]];
        let mut points = Vec::new();
        for i in 0..3000 {
            let c = truth[i % 3];
            points.push(c[0] + rng.random::<f32>() - 0.5);
            points.push(c[1] + rng.random::<f32>() - 0.5);
        }
        let options = KMeansOptions { num_clusters: 3, iterations: 5, seed: 4 };
        let got = kmeans(&points, 2, &options);
        for t in truth {
            let k = got.nearest(&t);
            assert!(sq_dist(got.center(k), &t) < 0.05, "centre {:?} far from {t:?}", got.center(k));
        }
        assert_eq!(kmeans(&points, 2, &options), got, "same seed, same result");
        assert_eq!(kmeans(&points[..4], 2, &options).len(), 2, "k is capped by the number of points");
    }
}
