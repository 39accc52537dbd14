//! Area under the recall curve of pose errors, as each protocol integrates it.
//!
//! Every function takes the per-pair pose errors (degrees, `max(rotation, translation)`) and a
//! threshold `t`, and returns the AUC in **percent** (0 … 100). No errors → 0.

/// COLMAP's own benchmark AUC (colmap protocol): `compute_auc` of
/// `benchmark/reconstruction/evaluation/utils.py` in the COLMAP repository, with its default
/// `min_error = 0`:
///
/// ```text
/// errors = np.sort(errors)
/// recalls = (np.arange(num_elems) + 1) / num_elems
/// recalls = np.r_[0, recalls]
/// errors = np.r_[0, errors]
/// last_index = np.searchsorted(errors, t, side="right")
/// r = np.r_[recalls[:last_index], recalls[last_index - 1]]
/// e = np.r_[errors[:last_index], t]
/// auc = np.trapezoid(r, x=e) / t * 100
/// ```
///
/// i.e. with the sorted errors `e_0 ≤ … ≤ e_{n−1}` the recall curve is the polyline through
/// `(0, 0), (e_0, 1/n), …, (e_k, (k+1)/n), …`, cut at the last error `≤ t` and continued
/// flat to `t`, integrated by the trapezoidal rule and divided by `t`. Between two errors it
/// rises linearly where the empirical recall is a step, so with `m` errors `≤ t`, the largest
/// being `e_{m−1}`, the trapezoids telescope to
/// `AUC@t = auc_exact@t + 100 · e_{m−1} / (2 n t)`: never lower than the step integral, by up
/// to `100 / (2n)` points. COLMAP's `process_scenes` passes `min_error = position_accuracy_gt`
/// (a per-dataset length in metres, applied to errors in degrees); that branch is not
/// reproduced here — the colmap protocol uses `min_error = 0`.
pub fn auc_colmap(errors: &[f64], t: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    let mut sorted: Vec<f64> = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    // Points (e_k, (k+1)/n) after the leading (0, 0), up to the last error ≤ t (`searchsorted`
    // right), then (t, recall of the last point).
    let mut area = 0.0;
    let (mut prev_x, mut prev_y) = (0.0, 0.0);
    for (k, &e) in sorted.iter().enumerate() {
        if e.partial_cmp(&t).is_none_or(|o| o == std::cmp::Ordering::Greater) {
            break;
        }
        let y = (k + 1) as f64 / n;
        area += (e - prev_x) * (y + prev_y) / 2.0;
        (prev_x, prev_y) = (e, y);
    }
    area += (t - prev_x) * prev_y;
    100.0 * area / t
}

/// Exact integral of the recall step function (`colmap-step` protocol).
///
/// `recall(e) = |{k : e_k ≤ e}| / n` is a step function, so
/// `AUC@t = (1/t) ∫₀ᵗ recall(e) de = Σ_{e_k < t} (t − e_k) / (t · n)`. It is the AUC the
/// colmap protocol reported before it followed COLMAP's [`auc_colmap`], which is higher by
/// `100 · max{e_k ≤ t} / (2 n t)`.
pub fn auc_exact(errors: &[f64], t: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    let area: f64 = errors.iter().filter(|&&e| e < t).map(|&e| t - e).sum();
    100.0 * area / (t * errors.len() as f64)
}

/// VGGT's `calculate_auc_np` (facebookresearch/vggt, `evaluation/test_co3d.py`):
///
/// ```text
/// bins = np.arange(max_threshold + 1)                 # edges 0, 1, …, T
/// histogram, _ = np.histogram(max_errors, bins=bins)
/// normalized_histogram = histogram / len(max_errors)
/// auc = np.mean(np.cumsum(normalized_histogram))
/// ```
///
/// `np.histogram`'s bins are `[k, k+1)` except the last, `[T−1, T]`, which is closed, and values
/// outside `[0, T]` are not counted; so with `acc_k = |{e ∈ [0, k)}| / n` for `k < T` and
/// `acc_T = |{e ∈ [0, T]}| / n`, `AUC@T = (1/T) Σ_{k=1..T} acc_k` — the mean accuracy at the
/// 1° edges, a left Riemann-like sum of the recall curve. `max_threshold` is a whole number of
/// degrees (`T ≥ 1`); VGGT returns a fraction, this returns percent.
pub fn auc_vggt_histogram(errors: &[f64], max_threshold: u32) -> f64 {
    if errors.is_empty() || max_threshold == 0 {
        return 0.0;
    }
    let t = max_threshold as usize;
    let mut histogram = vec![0usize; t];
    for &e in errors {
        if !(0.0..=t as f64).contains(&e) {
            continue;
        }
        // Bin k holds [k, k+1); the value T itself goes into the last bin.
        let k = (e.floor() as usize).min(t - 1);
        histogram[k] += 1;
    }
    let n = errors.len() as f64;
    let mut cumulative = 0.0;
    let mut sum_of_cumsum = 0.0;
    for count in histogram {
        cumulative += count as f64 / n;
        sum_of_cumsum += cumulative;
    }
    100.0 * sum_of_cumsum / t as f64
}

/// The official GLUEMAP `benchmark/evaluate.py` AUC (design notes, reference-notes.md §24.2):
/// with the errors sorted, the abscissae are `[0] + [e_k ≤ t] + [t]`, the ordinate at `x` is the
/// fraction of *all* errors `≤ x` (right-sided search), and the AUC is the trapezoidal integral
/// over those points divided by `t`. This integrates a piecewise-linear interpolation of the
/// empirical CDF, which rises linearly between consecutive errors where the true recall is a
/// step, so it is slightly higher than [`auc_exact`]. Unlike [`auc_colmap`] its ordinate at an
/// error is the recall *including* all ties at that error, and the polyline starts at
/// `(0, recall(0))`.
pub fn auc_trapezoid(errors: &[f64], t: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    let mut sorted: Vec<f64> = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    let recall = |x: f64| sorted.partition_point(|&e| e <= x) as f64 / n;
    let mut xs = Vec::with_capacity(sorted.len() + 2);
    xs.push(0.0);
    xs.extend(sorted.iter().copied().filter(|&e| e <= t));
    xs.push(t);
    let mut area = 0.0;
    let mut prev = (xs[0], recall(xs[0]));
    for &x in &xs[1..] {
        let y = recall(x);
        area += (x - prev.0) * (y + prev.1) / 2.0;
        prev = (x, y);
    }
    100.0 * area / t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// COLMAP's `compute_auc` transcribed verbatim (min_error = 0) and run with numpy 2.x:
    /// `compute_auc(np.array([0.5, 2, 10]), np.array([1, 3, 5]))` → `[25.0, 50.0, 56.666…]`.
    /// By hand: the polyline (0,0) (0.5,⅓) (2,⅔) (10,1); at t = 1 it is cut after 0.5 and
    /// continued at ⅓: area = 0.5·⅙ + 0.5·⅓ = ¼ → 25 %; at t = 3: 0.5·⅙ + 1.5·½ + 1·⅔ = 1.5 → 50 %;
    ///; at t = 5: 1.5 + 2·⅔ = 17/6 → 56.67 %.
    #[test]
    fn colmap_auc_matches_colmaps_compute_auc() {
        let e = [0.5, 2.0, 10.0];
        assert!(close(auc_colmap(&e, 1.0), 25.0));
        assert!(close(auc_colmap(&e, 3.0), 50.0));
        assert!(close(auc_colmap(&e, 5.0), 100.0 * 17.0 / 30.0));
        // Order does not matter; an error beyond every threshold only adds to n.
        assert!(close(auc_colmap(&[10.0, 2.0, 0.5], 3.0), 50.0));
        // Ties: (0,0) (0,¼) (0,½) (2,¾) (10,1) at t = 4 → 2·(½+¾)/2 + 2·¾ = 2.75 → 68.75 %
        // (the same value as gluemap-ref's trapezoid here, which starts at (0, ½)).
        assert!(close(auc_colmap(&[10.0, 0.0, 2.0, 0.0], 4.0), 68.75));
        // One error at t/2: (0,0) (2.5,1) (5,1) → 1.25 + 2.5 = 3.75 → 75 %.
        assert!(close(auc_colmap(&[2.5], 5.0), 75.0));
        // An error exactly at t is included (searchsorted right): (0,0) (3,1) → 50 %.
        assert!(close(auc_colmap(&[3.0], 3.0), 50.0));
        assert!(close(auc_colmap(&[0.0; 5], 1.0), 100.0));
        assert!(close(auc_colmap(&[180.0; 5], 30.0), 0.0));
        // Printed by the same numpy transcription.
        let e = [0.3, 0.7, 1.9, 2.2, 4.5, 7.0, 180.0];
        assert!((auc_colmap(&e, 1.0) - 19.285714285714285).abs() < 1e-12);
        assert!((auc_colmap(&e, 5.0) - 50.42857142857142).abs() < 1e-12);
        assert!((auc_colmap(&e, 30.0) - 79.47619047619047).abs() < 1e-12);
        assert_eq!(auc_colmap(&[], 3.0), 0.0);
    }

    #[test]
    fn colmap_auc_exceeds_the_step_integral_by_the_largest_error_below_t() {
        let e = [0.3, 0.7, 1.9, 2.2, 4.5, 7.0, 180.0];
        let n = e.len() as f64;
        for (t, largest) in [(1.0, 0.7), (2.0, 1.9), (5.0, 4.5), (30.0, 7.0), (0.1, 0.0)] {
            let expected = auc_exact(&e, t) + 100.0 * largest / (2.0 * n * t);
            assert!(close(auc_colmap(&e, t), expected), "t = {t}");
        }
    }

    #[test]
    fn step_auc_integrates_the_step_function() {
        // Errors 0, 1, 2, 10 at t = 4: area = (4 + 3 + 2 + 0) / 4 pairs = 9/4 → 9/16.
        assert!(close(auc_exact(&[0.0, 1.0, 2.0, 10.0], 4.0), 100.0 * 9.0 / 16.0));
        // All perfect → 100; all at 180 → 0; an error exactly at t contributes nothing.
        assert!(close(auc_exact(&[0.0; 5], 1.0), 100.0));
        assert!(close(auc_exact(&[180.0; 5], 30.0), 0.0));
        assert!(close(auc_exact(&[3.0], 3.0), 0.0));
        assert_eq!(auc_exact(&[], 3.0), 0.0);
        // One error at t/2: recall is 0 on [0, t/2) and 1 after → 50 %.
        assert!(close(auc_exact(&[2.5], 5.0), 50.0));
    }

    #[test]
    fn vggt_auc_follows_numpy_histogram_bins() {
        // T = 3, edges 0,1,2,3. Errors: 0.5 → bin 0; 1.0 → bin 1 (left-closed); 2.999 → bin 2;
        // 3.0 → bin 2 (last bin is closed); 3.5 → dropped. n = 5.
        // cumsum = [1/5, 2/5, 4/5] → mean = 7/15.
        let e = [0.5, 1.0, 2.999, 3.0, 3.5];
        assert!(close(auc_vggt_histogram(&e, 3), 100.0 * 7.0 / 15.0));
        // A single error just below 1° counts fully at every edge ≥ 1 → 100 %, while the exact
        // integral would give (3 − 0.999)/3.
        assert!(close(auc_vggt_histogram(&[0.999], 3), 100.0));
        assert!(close(auc_vggt_histogram(&[1.0], 3), 100.0 * 2.0 / 3.0));
        assert!(close(auc_vggt_histogram(&[0.0; 4], 1), 100.0));
        assert_eq!(auc_vggt_histogram(&[], 3), 0.0);
        assert_eq!(auc_vggt_histogram(&[1e6 * 57.29], 30), 0.0);
    }

    #[test]
    fn trapezoid_auc_interpolates_the_cdf() {
        // Errors 0 (twice), 2, 10 at t = 4: points x = [0, 0, 0, 2, 4],
        // y = [2/4, 2/4, 2/4, 3/4, 3/4] → area = 2·(2/4 + 3/4)/2 + 2·(3/4) = 1.25 + 1.5 = 2.75.
        assert!(close(auc_trapezoid(&[10.0, 0.0, 2.0, 0.0], 4.0), 100.0 * 2.75 / 4.0));
        // One error at t/2 (n = 1): y = [0, 1, 1] at x = [0, t/2, t] → area = t/4 + t/2 = 3t/4.
        assert!(close(auc_trapezoid(&[2.5], 5.0), 75.0));
        assert!(close(auc_trapezoid(&[0.0; 3], 1.0), 100.0));
        assert_eq!(auc_trapezoid(&[], 1.0), 0.0);
        // It is never below the exact integral.
        let e = [0.3, 0.7, 1.9, 2.2, 4.5, 7.0];
        assert!(auc_trapezoid(&e, 5.0) >= auc_exact(&e, 5.0));
    }
}
