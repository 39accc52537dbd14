//! VLAD global descriptors on a vocabulary learned from the collection, and kNN retrieval.
//!
//! VLAD (Jégou et al., "Aggregating local descriptors into a compact image representation",
//! CVPR 2010): for vocabulary words `c_1..c_K` and the local descriptors `x` of an image,
//! `v_k = Σ_{x: NN(x) = k} (x − c_k)`. Normalisation as in Arandjelović & Zisserman, "All about
//! VLAD" (CVPR 2013): intra-normalisation `v_k ← v_k / ‖v_k‖`, then the signed square root
//! `v ← sign(v)·√|v|` and a global L2 normalisation. Images are compared by the dot product of
//! their VLAD vectors; each image proposes its `num_neighbors` most similar images.
//!
//! Local descriptors: COLMAP's uint8 SIFT already holds `512·√(L1-normalised SIFT)` (RootSIFT,
//! Arandjelović & Zisserman 2012), so `x = byte / 512` is RootSIFT with unit L2 norm.

use gluemap_core::pipeline::stages::{Features, ImagePair, RetrievalInput, Retriever, StageError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::kmeans::{dot, kmeans, Centroids, KMeansOptions};

/// The VLAD retriever.
#[derive(Debug, Clone, PartialEq)]
pub struct Vlad {
    /// Vocabulary size `K` (VLAD dimension `K × 128`).
    pub num_words: usize,
    /// Neighbours proposed per image.
    pub num_neighbors: usize,
    /// Descriptors sampled from the collection to train the vocabulary.
    pub sample_size: usize,
    /// Lloyd iterations of the vocabulary k-means.
    pub kmeans_iterations: usize,
    pub seed: u64,
}

impl Default for Vlad {
    fn default() -> Self {
        Self { num_words: 64, num_neighbors: 100, sample_size: 100_000, kmeans_iterations: 10, seed: 0 }
    }
}

fn to_root_sift(bytes: &[u8], out: &mut Vec<f32>) {
    out.extend(bytes.iter().map(|&b| b as f32 / 512.0));
}

/// A trained vocabulary that turns an image's descriptors into a VLAD vector.
#[derive(Debug, Clone, PartialEq)]
pub struct VladEncoder {
    words: Centroids,
}

impl VladEncoder {
    /// Trains the vocabulary on `sample_size` descriptors drawn uniformly (seeded) from `images`.
    pub fn train(
        images: &[&Features],
        num_words: usize,
        sample_size: usize,
        iterations: usize,
        seed: u64,
    ) -> Result<Self, StageError> {
        let dim = common_dim(images)?;
        let counts: Vec<usize> = images.iter().map(|f| f.descriptors.len() / dim).collect();
        let total: usize = counts.iter().sum();
        if total == 0 {
            return Err(crate::failed("VLAD: the collection has no descriptors to learn a vocabulary from".into()));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut chosen: Vec<usize> = if total <= sample_size {
            (0..total).collect()
        } else {
            rand::seq::index::sample(&mut rng, total, sample_size.max(1)).into_vec()
        };
        chosen.sort_unstable();
        // Map global descriptor indices to (image, row) by walking the images once.
        let mut sample = Vec::with_capacity(chosen.len() * dim);
        let (mut image, mut first) = (0usize, 0usize);
        for g in chosen {
            while g >= first + counts[image] {
                first += counts[image];
                image += 1;
            }
            let row = g - first;
            to_root_sift(&images[image].descriptors[row * dim..(row + 1) * dim], &mut sample);
        }
        let options = KMeansOptions { num_clusters: num_words, iterations, seed: seed.wrapping_add(1) };
        Ok(Self { words: kmeans(&sample, dim, &options) })
    }

    pub fn num_words(&self) -> usize {
        self.words.len()
    }

    /// The normalised VLAD vector (`num_words × dim`); all zeros for an image without descriptors.
    pub fn encode(&self, features: &Features) -> Vec<f32> {
        let dim = self.words.dim;
        let mut v = vec![0f32; self.words.len() * dim];
        let mut x = Vec::with_capacity(dim);
        for bytes in features.descriptors.chunks_exact(dim) {
            x.clear();
            to_root_sift(bytes, &mut x);
            let k = self.words.nearest(&x);
            for ((acc, &xi), &ci) in v[k * dim..(k + 1) * dim].iter_mut().zip(&x).zip(self.words.center(k)) {
                *acc += xi - ci;
            }
        }
        for block in v.chunks_exact_mut(dim) {
            let norm = dot(block, block).sqrt();
            if norm > 0.0 {
                block.iter_mut().for_each(|a| *a /= norm);
            }
        }
        v.iter_mut().for_each(|a| *a = a.signum() * a.abs().sqrt());
        let norm = dot(&v, &v).sqrt();
        if norm > 0.0 {
            v.iter_mut().for_each(|a| *a /= norm);
        }
        v
    }
}

fn common_dim(images: &[&Features]) -> Result<usize, StageError> {
    let mut dim = None;
    for (i, f) in images.iter().enumerate() {
        if f.descriptors.is_empty() {
            continue;
        }
        if f.descriptor_dim == 0 || !f.descriptors.len().is_multiple_of(f.descriptor_dim) {
            return Err(crate::failed(format!(
                "VLAD: image #{i}: {} descriptor bytes are not rows of dimension {}",
                f.descriptors.len(),
                f.descriptor_dim
            )));
        }
        match dim {
            None => dim = Some(f.descriptor_dim),
            Some(d) if d != f.descriptor_dim => {
                return Err(crate::failed(format!(
                    "VLAD: image #{i} has descriptor dimension {}, others {d}",
                    f.descriptor_dim
                )))
            }
            Some(_) => {}
        }
    }
    dim.ok_or_else(|| crate::failed("VLAD: the collection has no descriptors to learn a vocabulary from".into()))
}

/// For each row, the `k` most similar other rows by dot product (ties: lower index first).
pub(crate) fn knn(vectors: &[Vec<f32>], k: usize) -> Vec<Vec<usize>> {
    let n = vectors.len();
    (0..n)
        .into_par_iter()
        .map(|i| {
            let mut sims: Vec<(f32, usize)> =
                (0..n).filter(|&j| j != i).map(|j| (dot(&vectors[i], &vectors[j]), j)).collect();
            let by_similarity = |a: &(f32, usize), b: &(f32, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
            if sims.len() > k {
                sims.select_nth_unstable_by(k, by_similarity);
                sims.truncate(k);
            }
            sims.sort_by(by_similarity);
            sims.into_iter().map(|(_, j)| j).collect()
        })
        .collect()
}

impl Retriever for Vlad {
    fn name(&self) -> &str {
        "vlad"
    }

    fn candidate_pairs(&self, images: &[RetrievalInput<'_>]) -> Result<Vec<ImagePair>, StageError> {
        if images.len() < 2 {
            return Ok(Vec::new());
        }
        let features: Vec<&Features> = images.iter().map(|i| i.features).collect();
        let encoder =
            VladEncoder::train(&features, self.num_words, self.sample_size, self.kmeans_iterations, self.seed)?;
        let vectors: Vec<Vec<f32>> = features.par_iter().map(|f| encoder.encode(f)).collect();
        let neighbours = knn(&vectors, self.num_neighbors);
        let pairs = neighbours
            .iter()
            .enumerate()
            .flat_map(|(i, ns)| ns.iter().map(move |&j| ImagePair::new(images[i].image_id, images[j].image_id)))
            .collect();
        Ok(crate::canonical(pairs))
    }
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::*;

    fn sift_like(rng: &mut ChaCha8Rng, n: usize) -> Vec<u8> {
        let mut out = Vec::with_capacity(n * 128);
        for _ in 0..n {
            let v: Vec<f32> = (0..128).map(|_| rng.random::<f32>().powi(4)).collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            out.extend(v.iter().map(|x| (512.0 * x / norm).round().min(255.0) as u8));
        }
        out
    }

    /// Two "scenes", each a pool of distinctive descriptors; every image of a scene sees a random
    /// subset of its pool with noise, like overlapping views of one place.
    fn two_scenes(rng: &mut ChaCha8Rng, per_scene: usize) -> Vec<(usize, Features)> {
        let pools = [sift_like(rng, 400), sift_like(rng, 400)];
        let mut images = Vec::new();
        for i in 0..2 * per_scene {
            let scene = i % 2;
            let mut descriptors = Vec::new();
            for _ in 0..150 {
                let row = rng.random_range(0..400);
                descriptors.extend(
                    pools[scene][row * 128..(row + 1) * 128]
                        .iter()
                        .map(|&b| (b as i32 + rng.random_range(-8..=8)).clamp(0, 255) as u8),
                );
            }
            images.push((scene, Features { keypoints: Vec::new(), descriptor_dim: 128, descriptors }));
        }
        images
    }

    #[test]
    fn neighbours_come_from_the_same_scene_and_seeds_reproduce() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let images = two_scenes(&mut rng, 6);
        let names: Vec<String> = (0..images.len()).map(|i| format!("{i}.jpg")).collect();
        let inputs: Vec<RetrievalInput<'_>> = images
            .iter()
            .zip(&names)
            .enumerate()
            .map(|(i, ((_, f), name))| RetrievalInput { image_id: i as u32 + 1, name, features: f })
            .collect();
        let vlad = Vlad { num_words: 16, num_neighbors: 3, sample_size: 1000, kmeans_iterations: 5, seed: 7 };
        let pairs = vlad.candidate_pairs(&inputs).unwrap();
        let scene = |id: u32| images[id as usize - 1].0;
        let same = pairs.iter().filter(|p| scene(p.first) == scene(p.second)).count();
        assert_eq!(same, pairs.len(), "cross-scene pairs retrieved: {pairs:?}");
        assert!(pairs.len() >= 12 * 3 / 2, "every image proposes 3 neighbours");
        assert_eq!(vlad.candidate_pairs(&inputs).unwrap(), pairs, "same seed, same pairs");
    }

    #[test]
    fn vlad_vectors_are_unit_and_zero_for_featureless_images() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let images = two_scenes(&mut rng, 2);
        let refs: Vec<&Features> = images.iter().map(|(_, f)| f).collect();
        let encoder = VladEncoder::train(&refs, 8, 500, 3, 1).unwrap();
        let v = encoder.encode(refs[0]);
        assert_eq!(v.len(), 8 * 128);
        assert!((dot(&v, &v) - 1.0).abs() < 1e-4);
        assert!(encoder.encode(&Features::default()).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn bad_descriptors_are_errors() {
        let empty = Features::default();
        assert!(VladEncoder::train(&[&empty, &empty], 8, 100, 3, 1).is_err());
        let ragged = Features { keypoints: Vec::new(), descriptor_dim: 128, descriptors: vec![0; 100] };
        assert!(VladEncoder::train(&[&ragged], 8, 100, 3, 1).is_err());
    }

    #[test]
    fn knn_ranks_by_similarity() {
        let v = vec![vec![1.0, 0.0], vec![0.9, 0.1], vec![0.0, 1.0], vec![0.8, 0.2]];
        assert_eq!(knn(&v, 2), vec![vec![1, 3], vec![0, 3], vec![3, 1], vec![0, 1]]);
    }
}
