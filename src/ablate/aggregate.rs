//! Aggregate statistics over a table's rows, as rliable computes them (Agarwal et al., NeurIPS
//! 2021): the interquartile mean of normalised scores, stratified bootstrap confidence
//! intervals (rows as strata, seeds resampled within each), the probability of improvement of
//! one arm over another, and performance profiles.
//!
//! An *arm* is what a table compares (a method, an η, a context length); its scores are
//! grouped by *stratum* (the dataset or row each run was trained on), one score per seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Bootstrap resamples for every interval, as the reports compute them.
pub const RESAMPLES: usize = 2000;
/// The seed of the reports' bootstrap streams, so a report rewritten from the same records is
/// the same report.
pub const BOOTSTRAP_SEED: u64 = 0x1D_B007;
/// The intervals' coverage.
pub const CONFIDENCE: f64 = 0.95;

/// One arm's scores: per stratum, one score per run.
pub type Strata = [Vec<f64>];

/// The mean of the middle half of `scores`: a quarter of them cut from each end, rounded
/// down, as `scipy.stats.trim_mean(scores, 0.25)` (rliable's IQM). NaN for no scores.
pub fn interquartile_mean(scores: &[f64]) -> f64 {
    if scores.is_empty() {
        return f64::NAN;
    }
    let mut sorted = scores.to_vec();
    sorted.sort_by(f64::total_cmp);
    let cut = sorted.len() / 4;
    let middle = &sorted[cut..sorted.len() - cut];
    middle.iter().sum::<f64>() / middle.len() as f64
}

/// The IQM of every run of every stratum together.
pub fn aggregate_iqm(strata: &Strata) -> f64 {
    let all: Vec<f64> = strata.iter().flatten().copied().collect();
    interquartile_mean(&all)
}

/// P(X > Y): per stratum, the fraction of (x, y) run pairs with x above y, ties counting
/// half (the Mann–Whitney statistic over the pairs), averaged over the strata both arms have
/// runs in. NaN where they share none.
pub fn probability_of_improvement(x: &Strata, y: &Strata) -> f64 {
    let per_stratum: Vec<f64> = x
        .iter()
        .zip(y)
        .filter(|(a, b)| !a.is_empty() && !b.is_empty())
        .map(|(a, b)| {
            let wins: f64 = a
                .iter()
                .flat_map(|&xi| {
                    b.iter().map(move |&yj| match xi.total_cmp(&yj) {
                        std::cmp::Ordering::Greater => 1.0,
                        std::cmp::Ordering::Equal => 0.5,
                        std::cmp::Ordering::Less => 0.0,
                    })
                })
                .sum();
            wins / (a.len() * b.len()) as f64
        })
        .collect();
    if per_stratum.is_empty() {
        return f64::NAN;
    }
    per_stratum.iter().sum::<f64>() / per_stratum.len() as f64
}

/// A resample of `strata`: in each stratum, as many runs drawn with replacement from its own.
fn resample(strata: &Strata, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    strata
        .iter()
        .map(|runs| {
            (0..runs.len())
                .map(|_| runs[rng.random_range(0..runs.len())])
                .collect()
        })
        .collect()
}

/// The `q`-quantile of sorted `values`, interpolated linearly between order statistics (numpy's
/// default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let position = q * (sorted.len() - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

/// The central `confidence` interval of bootstrap `values` (the percentile method).
fn percentile_interval(mut values: Vec<f64>, confidence: f64) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    (quantile(&values, tail), quantile(&values, 1.0 - tail))
}

/// The percentile interval of `statistic` at `confidence` over `resamples` stratified bootstrap
/// resamples of `strata`, drawn from `seed`. `None` where a stratum has no run.
pub fn bootstrap_interval(
    strata: &Strata,
    statistic: impl Fn(&Strata) -> f64,
    resamples: usize,
    confidence: f64,
    seed: u64,
) -> Option<(f64, f64)> {
    if strata.is_empty() || strata.iter().any(Vec::is_empty) || resamples == 0 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values = (0..resamples).map(|_| statistic(&resample(strata, &mut rng)));
    Some(percentile_interval(values.collect(), confidence))
}

/// The percentile interval of P(X > Y), each arm's runs resampled within each stratum, both
/// from one stream.
pub fn improvement_interval(
    x: &Strata,
    y: &Strata,
    resamples: usize,
    confidence: f64,
    seed: u64,
) -> Option<(f64, f64)> {
    let (x, y): (Vec<Vec<f64>>, Vec<Vec<f64>>) = x
        .iter()
        .zip(y)
        .filter(|(a, b)| !a.is_empty() && !b.is_empty())
        .map(|(a, b)| (a.clone(), b.clone()))
        .unzip();
    if x.is_empty() || resamples == 0 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values = (0..resamples).map(|_| {
        let (a, b) = (resample(&x, &mut rng), resample(&y, &mut rng));
        probability_of_improvement(&a, &b)
    });
    Some(percentile_interval(values.collect(), confidence))
}

/// The fraction of `scores` above each of `thresholds` (a performance profile).
pub fn performance_profile(scores: &[f64], thresholds: &[f64]) -> Vec<f64> {
    thresholds
        .iter()
        .map(|&t| scores.iter().filter(|&&s| s > t).count() as f64 / scores.len().max(1) as f64)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn the_iqm_is_the_mean_of_the_middle_half() {
        // 8 scores: 2 cut from each end, the mean of 3, 4, 5, 6.
        let eight = [8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0];
        assert_eq!(interquartile_mean(&eight), 4.5);
        // 5 scores: floor(5/4) = 1 from each end, as scipy's trim_mean(…, 0.25).
        assert_eq!(interquartile_mean(&[100.0, 1.0, 2.0, 3.0, -50.0]), 2.0);
        // 3 scores: nothing cut; the plain mean.
        assert_eq!(interquartile_mean(&[0.0, 3.0, 9.0]), 4.0);
        assert!(interquartile_mean(&[]).is_nan());
        // Over strata, every run together.
        assert_eq!(
            aggregate_iqm(&[vec![8.0, 1.0, 7.0, 2.0], vec![6.0, 3.0, 5.0, 4.0]]),
            4.5
        );
    }

    #[test]
    fn improvement_is_a_half_between_equals_and_counts_ties_half() {
        let a = vec![vec![1.0, 5.0, 9.0], vec![-2.0, 0.0, 2.0]];
        assert_eq!(probability_of_improvement(&a, &a), 0.5);
        let above = vec![vec![10.0, 11.0], vec![3.0, 4.0]];
        assert_eq!(probability_of_improvement(&above, &a), 1.0);
        assert_eq!(probability_of_improvement(&a, &above), 0.0);
        // One stratum: x = 2 against y = 1, 2, 3 → (1 + 0.5 + 0) / 3.
        let p = probability_of_improvement(&[vec![2.0]], &[vec![1.0, 2.0, 3.0]]);
        assert!((p - 0.5).abs() < 1e-12, "{p}");
        // Strata averaged, not pooled: 1 in the first, 0 in the second.
        let p = probability_of_improvement(&[vec![5.0], vec![0.0]], &[vec![1.0, 2.0], vec![3.0]]);
        assert_eq!(p, 0.5);
        // A stratum one arm lacks does not count.
        let p = probability_of_improvement(&[vec![5.0], vec![]], &[vec![1.0], vec![3.0]]);
        assert_eq!(p, 1.0);
    }

    #[test]
    fn identical_arms_have_an_interval_around_a_half() {
        let a = vec![
            vec![1.0, 5.0, 9.0],
            vec![-2.0, 0.0, 2.0],
            vec![4.0, 4.5, 7.0],
        ];
        let (low, high) = improvement_interval(&a, &a, RESAMPLES, CONFIDENCE, 3).unwrap();
        assert!(low < 0.5 && high > 0.5, "({low}, {high})");
        assert!(improvement_interval(&[vec![]], &[vec![1.0]], 10, 0.95, 0).is_none());
    }

    /// The 95 % interval of the IQM of normal scores (whose IQM and mean are the same number)
    /// contains the true value at about its nominal rate: 400 synthetic tables of 5 strata × 10
    /// runs, each interval from 2000 resamples, every stream seeded.
    #[test]
    fn the_bootstrap_interval_covers_the_truth_at_its_nominal_rate() {
        let truth = 40.0;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 12.0).unwrap();
        let experiments = 400;
        let covered = (0..experiments)
            .filter(|&e| {
                let strata: Vec<Vec<f64>> = (0..5)
                    .map(|_| (0..10).map(|_| truth + noise.sample(&mut rng)).collect())
                    .collect();
                let (low, high) =
                    bootstrap_interval(&strata, aggregate_iqm, RESAMPLES, CONFIDENCE, e).unwrap();
                low <= truth && truth <= high
            })
            .count();
        let rate = covered as f64 / experiments as f64;
        assert!((0.90..=0.99).contains(&rate), "coverage {rate}");
    }

    #[test]
    fn the_interval_holds_the_statistic_and_repeats_from_its_seed() {
        let strata = vec![vec![10.0, 20.0, 30.0], vec![5.0, 50.0, 60.0]];
        let iqm = aggregate_iqm(&strata);
        let (low, high) = bootstrap_interval(&strata, aggregate_iqm, 500, 0.95, 7).unwrap();
        assert!(low <= iqm && iqm <= high, "{low} {iqm} {high}");
        assert_eq!(
            bootstrap_interval(&strata, aggregate_iqm, 500, 0.95, 7),
            Some((low, high))
        );
        assert!(bootstrap_interval(&[vec![1.0], vec![]], aggregate_iqm, 10, 0.95, 0).is_none());
    }

    #[test]
    fn a_profile_is_the_fraction_above_each_threshold() {
        let scores = [0.0, 10.0, 20.0, 30.0];
        assert_eq!(
            performance_profile(&scores, &[-1.0, 0.0, 15.0, 30.0]),
            vec![1.0, 0.75, 0.5, 0.0]
        );
    }
}
