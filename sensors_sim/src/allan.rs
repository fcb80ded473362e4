//! Overlapping Allan deviation (IEEE Std 952), the standard check of an inertial sensor's
//! white noise (slope -1/2: the noise density N at tau = 1 s) and bias random walk (slope
//! +1/2: sigma = K sqrt(tau / 3)).

/// Overlapping Allan deviation of a rate signal `y` sampled at `rate_hz`, at cluster times
/// `taus_s` (each rounded to a whole number of samples; taus longer than a third of the
/// record are skipped). Returns `(tau_s, adev)` pairs.
pub fn overlapping_adev(y: &[f64], rate_hz: f64, taus_s: &[f64]) -> Vec<(f64, f64)> {
    let n = y.len();
    let tau0 = 1.0 / rate_hz;
    // Integrated signal ("phase"): theta_k = tau0 * sum_{i<k} y_i.
    let mut theta = Vec::with_capacity(n + 1);
    theta.push(0.0);
    let mut acc = 0.0;
    for v in y {
        acc += v * tau0;
        theta.push(acc);
    }
    let mut out = Vec::new();
    for &tau in taus_s {
        let m = (tau / tau0).round() as usize;
        if m == 0 || 3 * m > n {
            continue;
        }
        let terms = n + 1 - 2 * m;
        let mut sum = 0.0;
        for k in 0..terms {
            let d = theta[k + 2 * m] - 2.0 * theta[k + m] + theta[k];
            sum += d * d;
        }
        let t = m as f64 * tau0;
        out.push((t, (sum / (2.0 * t * t * terms as f64)).sqrt()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn white_noise_falls_as_one_over_root_tau() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let rate = 100.0;
        let density = 0.01; // units / sqrt(Hz)
        let sigma = density * f64::sqrt(rate);
        let y: Vec<f64> = (0..1_000_000)
            .map(|_| sigma * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng))
            .collect();
        for (tau, adev) in overlapping_adev(&y, rate, &[0.1, 1.0, 10.0, 100.0]) {
            let want = density / tau.sqrt();
            assert!((adev / want - 1.0).abs() < 0.08, "tau {tau}: {adev} vs {want}");
        }
    }
}
