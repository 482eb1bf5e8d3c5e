//! How well a confidence score predicts registration success: AUROC (the Mann–Whitney U
//! statistic, ties counted half) and the threshold that separates best (Youden's J).

/// Area under the ROC curve of `scores` against `labels` (true = success): the probability that
/// a random success scores above a random failure. NaN when either class is empty.
pub fn auroc(scores: &[f64], labels: &[bool]) -> f64 {
    let pos: Vec<f64> = scores.iter().zip(labels).filter(|(_, &l)| l).map(|(s, _)| *s).collect();
    let neg: Vec<f64> = scores.iter().zip(labels).filter(|(_, &l)| !l).map(|(s, _)| *s).collect();
    if pos.is_empty() || neg.is_empty() {
        return f64::NAN;
    }
    let mut u = 0.0;
    for p in &pos {
        for n in &neg {
            u += if p > n {
                1.0
            } else if p == n {
                0.5
            } else {
                0.0
            };
        }
    }
    u / (pos.len() * neg.len()) as f64
}

/// The threshold t maximising TPR − FPR for "success iff score ≥ t", with that J; candidates are
/// the midpoints between consecutive distinct scores. None when either class is empty.
pub fn youden_threshold(scores: &[f64], labels: &[bool]) -> Option<(f64, f64)> {
    let (np, nn) = labels.iter().fold((0usize, 0usize), |(p, n), &l| if l { (p + 1, n) } else { (p, n + 1) });
    if np == 0 || nn == 0 {
        return None;
    }
    let mut s: Vec<f64> = scores.to_vec();
    s.sort_by(f64::total_cmp);
    s.dedup();
    let mut best: Option<(f64, f64)> = None;
    let cands = s.windows(2).map(|w| 0.5 * (w[0] + w[1])).chain([s[0]]);
    for t in cands {
        let tp = scores.iter().zip(labels).filter(|(x, &l)| l && **x >= t).count();
        let fp = scores.iter().zip(labels).filter(|(x, &l)| !l && **x >= t).count();
        let j = tp as f64 / np as f64 - fp as f64 / nn as f64;
        if best.is_none_or(|(_, bj)| j > bj) {
            best = Some((t, j));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separable_random_and_inverted_scores() {
        let labels = [true, true, true, false, false];
        assert_eq!(auroc(&[0.9, 0.8, 0.7, 0.2, 0.1], &labels), 1.0);
        assert_eq!(auroc(&[0.1, 0.2, 0.3, 0.8, 0.9], &labels), 0.0);
        assert_eq!(auroc(&[0.5; 5], &labels), 0.5);
        // one misordered pair of 6
        assert!((auroc(&[0.9, 0.8, 0.15, 0.2, 0.1], &labels) - 5.0 / 6.0).abs() < 1e-12);
        assert!(auroc(&[0.3, 0.4], &[true, true]).is_nan());
        let (t, j) = youden_threshold(&[0.9, 0.8, 0.7, 0.2, 0.1], &labels).unwrap();
        assert!((t - 0.45).abs() < 1e-12 && (j - 1.0).abs() < 1e-12, "{t} {j}");
        assert!(youden_threshold(&[0.1], &[false]).is_none());
    }
}
