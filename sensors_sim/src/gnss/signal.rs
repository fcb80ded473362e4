//! What the receiver's tracking loops make of the paths that arrive: one composite signal,
//! the sum of the paths' replicas and a diffuse (Rician) component, through an early-late
//! delay lock loop and a phase lock loop.
//!
//! The code correlation of the C/A code is the triangle `R(x) = max(0, 1 - |x|)` (x in
//! chips); the composite correlation at a code delay `tau` (m) is
//! `C(tau) = sum_k a_k e^(j phi_k) R((tau - delay_k) / chip)`. The DLL is a non-coherent
//! early-minus-late power discriminator with a correlator spacing of `d` chips: it settles
//! where `|C(eps - d/2 chip)|^2 = |C(eps + d/2 chip)|^2`, searched within half a spacing of
//! the strongest path (a receiver tracks the strongest peak). `eps` is the code's error:
//! the classic multipath error envelope (for one replica of relative amplitude `alpha` and
//! delay `delta` well inside the spacing, `alpha delta cos(phi) / (1 + alpha cos(phi))`; at
//! most about `alpha d/2` chips for longer delays, and nothing beyond `1 + d/2` chips),
//! and the full NLOS delay when only reflections arrive. The PLL locks to the phase of the
//! prompt `C(eps)`: its carrier error relative to the strongest path is at most a quarter
//! cycle for a weaker replica. The signal's power is `|C(eps)|^2`: C/N0 rises and falls by
//! tens of dB-Hz as the replicas' phases turn with the geometry (fading).
//!
//! The diffuse component (scattering off rough surfaces and clutter the world does not
//! draw) is a complex Gauss-Markov process per satellite at the strongest path's delay,
//! of power `10^(-K/10)` of the strongest path's (`rician_k_db`), decorrelating
//! over 10 s at rest and over about two carrier wavelengths of antenna motion.

use super::constellation::{CHIP_M, LAMBDA_L1_M};
use super::paths::Path;
use msgs::sensors::SignalPath;
use nalgebra::Complex;

/// The tracking loops' view of one satellite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// How the strongest path arrives.
    pub kind: SignalPath,
    /// The strongest path's identity.
    pub id: u32,
    /// Code delay error over the direct geometric range, m.
    pub code_error_m: f64,
    /// Carrier delay over the direct geometric range, m.
    pub carrier_error_m: f64,
    /// Signal power over an unobstructed direct signal's, dB.
    pub gain_db: f64,
}

fn triangle(x: f64) -> f64 {
    (1.0 - x.abs()).max(0.0)
}

/// A path's replica: its complex amplitude (amplitude and carrier phase) and delay, m.
#[derive(Clone, Copy)]
struct Replica {
    gain: Complex<f64>,
    delay_m: f64,
}

fn correlation(replicas: &[Replica], tau_m: f64) -> Complex<f64> {
    let mut c = Complex::new(0.0, 0.0);
    for r in replicas {
        c += r.gain * triangle((tau_m - r.delay_m) / CHIP_M);
    }
    c
}

/// The composite signal of `paths` with the `diffuse` component through the loops, with
/// a correlator spacing of `spacing_chips`; `None` when nothing arrives.
pub fn track(paths: &[Path], diffuse: Complex<f64>, spacing_chips: f64) -> Option<Tracked> {
    let strongest = paths.iter().copied().reduce(|best, p| {
        if p.amplitude > best.amplitude + 1e-12 || (p.amplitude > best.amplitude - 1e-12 && p.delay_m < best.delay_m) {
            p
        } else {
            best
        }
    })?;
    // The phasors once (the loop below evaluates the correlation ~60 times).
    let replicas: Vec<Replica> = paths
        .iter()
        .map(|p| Replica { gain: Complex::from_polar(p.amplitude, p.phase_rad), delay_m: p.delay_m })
        .chain(std::iter::once(Replica { gain: diffuse, delay_m: strongest.delay_m }))
        .collect();
    let half = 0.5 * spacing_chips * CHIP_M;
    let disc = |eps: f64| correlation(&replicas, eps - half).norm_sqr() - correlation(&replicas, eps + half).norm_sqr();
    let (mut lo, mut hi) = (strongest.delay_m - half, strongest.delay_m + half);
    // Bisection to a micrometre (the bracket is at most a chip, 293 m, wide: 28 rounds).
    let eps = if disc(lo) < 0.0 && disc(hi) > 0.0 {
        while hi - lo > 1e-6 {
            let mid = 0.5 * (lo + hi);
            if disc(mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    } else {
        strongest.delay_m
    };
    let prompt = correlation(&replicas, eps);
    if prompt.norm() < 1e-3 {
        return None;
    }
    let turn = (prompt / Complex::from_polar(1.0, strongest.phase_rad)).arg();
    Some(Tracked {
        kind: strongest.kind,
        id: strongest.id,
        code_error_m: eps,
        carrier_error_m: strongest.delay_m - turn * LAMBDA_L1_M / (2.0 * std::f64::consts::PI),
        gain_db: 20.0 * prompt.norm().log10(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(kind: SignalPath, a: f64, delay_m: f64, phase_rad: f64) -> Path {
        Path { kind, id: 0, amplitude: a, delay_m, phase_rad }
    }

    /// The textbook envelope for one replica: in phase it delays the code by
    /// `alpha delta / (1 + alpha)`, out of phase it advances it by `alpha delta / (1 - alpha)`,
    /// and beyond 1.5 chips (1-chip spacing) it does nothing; the carrier error is at most
    /// `atan(alpha / sqrt(1 - alpha^2))` of a cycle's 2 pi.
    #[test]
    fn one_replica_gives_the_multipath_error_envelope() {
        let direct = path(SignalPath::Direct, 1.0, 0.0, 0.0);
        let zero = Complex::new(0.0, 0.0);
        let (alpha, delta) = (0.3, 30.0);
        let inphase = track(&[direct, path(SignalPath::Reflected, alpha, delta, 0.0)], zero, 1.0).expect("tracked");
        assert!((inphase.code_error_m - alpha * delta / (1.0 + alpha)).abs() < 0.01, "{inphase:?}");
        let eps = inphase.code_error_m;
        let prompt = 1.0 - eps / CHIP_M + alpha * (1.0 - (delta - eps) / CHIP_M);
        assert!((inphase.gain_db - 20.0 * prompt.log10()).abs() < 1e-6);
        let anti = track(&[direct, path(SignalPath::Reflected, alpha, delta, std::f64::consts::PI)], zero, 1.0)
            .expect("tracked");
        assert!((anti.code_error_m + alpha * delta / (1.0 - alpha)).abs() < 0.02, "{anti:?}");
        let far = track(&[direct, path(SignalPath::Reflected, alpha, 1.6 * CHIP_M, 0.0)], zero, 1.0).expect("tracked");
        assert!(far.code_error_m.abs() < 1e-6 && far.carrier_error_m.abs() < 1e-9);
        // A narrow correlator (0.1 chip) cuts the error of a 100 m replica.
        let wide = track(&[direct, path(SignalPath::Reflected, alpha, 100.0, 0.0)], zero, 1.0).expect("tracked");
        let narrow = track(&[direct, path(SignalPath::Reflected, alpha, 100.0, 0.0)], zero, 0.1).expect("tracked");
        assert!(narrow.code_error_m < 0.2 * wide.code_error_m, "{narrow:?} vs {wide:?}");
        let mut worst: f64 = 0.0;
        for k in 0..64 {
            let phi = f64::from(k) * std::f64::consts::PI / 32.0;
            let t = track(&[direct, path(SignalPath::Reflected, alpha, 5.0, phi)], zero, 1.0).expect("tracked");
            worst = worst.max(t.carrier_error_m.abs());
        }
        let bound = (alpha / (1.0 - alpha * alpha).sqrt()).atan() * LAMBDA_L1_M / (2.0 * std::f64::consts::PI);
        assert!(worst <= bound + 1e-6 && worst > 0.95 * bound, "{worst} vs {bound}");
    }

    #[test]
    fn only_a_reflection_gives_its_whole_delay() {
        let zero = Complex::new(0.0, 0.0);
        let t = track(&[path(SignalPath::Reflected, 0.3, 42.0, 1.0)], zero, 1.0).expect("tracked");
        assert!((t.code_error_m - 42.0).abs() < 1e-6 && (t.carrier_error_m - 42.0).abs() < 1e-9);
        assert!((t.gain_db - 20.0 * 0.3f64.log10()).abs() < 1e-6 && t.kind == SignalPath::Reflected);
        assert!(track(&[], zero, 1.0).is_none());
    }
}
