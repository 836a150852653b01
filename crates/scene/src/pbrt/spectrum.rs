//! Spectra to RGB. pbrt-v4 is spectral and the native scene holds RGB, so every spectral
//! value is converted once at import (the spectral mode lifts these RGB values back to
//! smooth spectra, but for the indices kept whole, below):
//!
//! - `rgb` values are used as they are (pbrt-v4's RGB illuminant and albedo spectra
//!   reproduce the given RGB on an sRGB film).
//! - `blackbody` T: Planck's law integrated against the CIE 1931 observer (Wyman, Sloan and
//!   Shirley's analytic fit, 2013), normalised to luminance Y = 1 as pbrt-v4 normalises light
//!   spectra, then converted to linear sRGB.
//! - Sampled spectra `[lambda value ...]`: integrated the same way; as an emitter, normalised
//!   to Y = 1; as a reflectance, under an illuminant approximated by a 6504 K black body (D65's
//!   correlated colour temperature).
//! - Named spectra: conductors' `metal-*-eta` / `metal-*-k` by RGB values fitted at roughly
//!   650, 550 and 450 nm (the values rendering practice uses for these metals); glasses by
//!   their index at the sodium d line; standard illuminants as white (D65), or as a black body
//!   (A: 2856 K).
//! - Kept whole for the spectral mode besides: a conductor's sampled eta and k, a glass's
//!   index spectrum (a named glass's from its Sellmeier coefficients), which disperses, and
//!   a light's `blackbody` or sampled `L` or `I` (the native format's emission spectra).

use rackfocus_core::spectrum::{each_nm, planck, sampled, Beyond};

/// CIE 1931 colour matching functions, analytic multi-lobe fit (Wyman et al. 2013).
fn cie_xyz(lambda: f64) -> [f64; 3] {
    let g = |x: f64, mu: f64, s1: f64, s2: f64| {
        let t = (x - mu) / if x < mu { s1 } else { s2 };
        rackfocus_core::math::f64::exp(-0.5 * t * t)
    };
    let x = 1.056 * g(lambda, 599.8, 37.9, 31.0) + 0.362 * g(lambda, 442.0, 16.0, 26.7)
        - 0.065 * g(lambda, 501.1, 20.4, 26.2);
    let y = 0.821 * g(lambda, 568.8, 46.9, 40.5) + 0.286 * g(lambda, 530.9, 16.3, 31.1);
    let z = 1.217 * g(lambda, 437.0, 11.8, 36.0) + 0.681 * g(lambda, 459.0, 26.0, 13.8);
    [x, y, z]
}

fn xyz_to_srgb(xyz: [f64; 3]) -> [f64; 3] {
    let [x, y, z] = xyz;
    [
        3.2404542 * x - 1.5371385 * y - 0.4985314 * z,
        -0.9692660 * x + 1.8760108 * y + 0.0415560 * z,
        0.0556434 * x - 0.2040259 * y + 1.0572252 * z,
    ]
}

/// Integrates `f` (per nm) against the observer over 360..830 nm.
fn integrate(f: impl Fn(f64) -> f64) -> [f64; 3] {
    let mut acc = [0.0; 3];
    let mut l = 360.0;
    while l <= 830.0 {
        let c = cie_xyz(l);
        let v = f(l);
        for k in 0..3 {
            acc[k] += c[k] * v;
        }
        l += 1.0;
    }
    acc
}

fn clamp_rgb(c: [f64; 3]) -> [f64; 3] {
    c.map(|v| v.max(0.0))
}

/// RGB of an emitter with a black-body spectrum at `t` kelvin, luminance 1.
pub fn blackbody_rgb(t: f64) -> [f64; 3] {
    let xyz = integrate(|l| planck(l, t));
    let y = xyz[1].max(1e-300);
    clamp_rgb(xyz_to_srgb(xyz.map(|v| v / y)))
}

/// A sampled spectrum as the function of whole nm from 360 to 830 that `integrate` reads,
/// computed in one pass (a spectrum may hold 100,000 pairs).
fn per_nm(pairs: &[(f64, f64)], beyond: Beyond) -> impl Fn(f64) -> f64 {
    let v = each_nm(pairs, beyond);
    move |l| v[(l - 360.0) as usize]
}

/// RGB of a sampled emission spectrum, luminance 1 (0 beyond its wavelengths, as pbrt-v4).
pub fn emission_rgb(pairs: &[(f64, f64)]) -> [f64; 3] {
    let xyz = integrate(per_nm(pairs, Beyond::Zero));
    let y = xyz[1].max(1e-300);
    clamp_rgb(xyz_to_srgb(xyz.map(|v| v / y)))
}

/// RGB of a sampled reflectance spectrum under a D65-like illuminant (0 beyond its
/// wavelengths, as pbrt-v4).
pub fn reflectance_rgb(pairs: &[(f64, f64)]) -> [f64; 3] {
    let white = integrate(|l| planck(l, 6504.0));
    let r = per_nm(pairs, Beyond::Zero);
    let xyz = integrate(|l| r(l) * planck(l, 6504.0));
    let w = xyz_to_srgb(white.map(|v| v / white[1]));
    let c = xyz_to_srgb(xyz.map(|v| v / white[1]));
    // Divide by the illuminant's own RGB so a flat spectrum of 1 maps to (1, 1, 1).
    clamp_rgb([c[0] / w[0], c[1] / w[1], c[2] / w[2]])
}

/// An index of refraction (a metal's eta or k, a glass's eta) as RGB: sampled at 650, 550
/// and 450 nm, as the named metals are.
pub fn index_rgb(pairs: &[(f64, f64)]) -> [f64; 3] {
    [650.0, 550.0, 450.0].map(|l| sampled(pairs, l))
}

/// Most (wavelength, value) pairs a spectrum file may hold.
pub const MAX_SPD_PAIRS: usize = 100_000;

/// A spectrum file (pbrt-v4's `.spd`): whitespace-separated wavelength (nm) and value
/// pairs, `#` starting a comment; wavelengths increasing.
pub fn read_spd(text: &str) -> Result<Vec<(f64, f64)>, String> {
    let mut nums = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        for w in line.split_whitespace() {
            let v: f64 = w
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| format!("line {}: `{w}` is not a finite number", k + 1))?;
            nums.push((v, k + 1));
            if nums.len() > 2 * MAX_SPD_PAIRS {
                return Err(format!(
                    "more than {MAX_SPD_PAIRS} (wavelength, value) pairs"
                ));
            }
        }
    }
    if nums.is_empty() || nums.len() % 2 != 0 {
        return Err(format!(
            "{} numbers: a spectrum file holds (wavelength, value) pairs",
            nums.len()
        ));
    }
    let pairs: Vec<(f64, f64)> = nums.chunks(2).map(|c| (c[0].0, c[1].0)).collect();
    for (w, c) in pairs.windows(2).zip(nums.chunks(2).skip(1)) {
        if w[1].0 <= w[0].0 {
            return Err(format!(
                "line {}: wavelength {} does not increase on {}",
                c[0].1, w[1].0, w[0].0
            ));
        }
    }
    Ok(pairs)
}

/// Named spectra pbrt-v4 ships that scenes use. `None` for an unknown name.
pub fn named_rgb(name: &str) -> Option<[f64; 3]> {
    Some(match name {
        "metal-Cu-eta" => [0.200, 0.924, 1.102],
        "metal-Cu-k" => [3.912, 2.452, 2.142],
        "metal-Au-eta" => [0.143, 0.374, 1.442],
        "metal-Au-k" => [3.983, 2.385, 1.603],
        "metal-Ag-eta" => [0.155, 0.117, 0.138],
        "metal-Ag-k" => [4.828, 3.122, 2.147],
        "metal-Al-eta" => [1.657, 0.880, 0.521],
        "metal-Al-k" => [9.224, 6.270, 4.837],
        "metal-CuZn-eta" => [0.444, 0.527, 1.094],
        "metal-CuZn-k" => [3.695, 2.765, 1.829],
        "metal-MgO-eta" => [1.732, 1.739, 1.750],
        "metal-MgO-k" => [0.0, 0.0, 0.0],
        "metal-TiO2-eta" => [2.874, 2.997, 3.266],
        "metal-TiO2-k" => [0.0, 0.0, 0.0],
        "stdillum-D65" | "stdillum-D50" | "illum-acesD60" => [1.0, 1.0, 1.0],
        "stdillum-A" => return Some(blackbody_rgb(2856.0)),
        _ => {
            let ior = glass_ior(name)?;
            [ior, ior, ior]
        }
    })
}

/// Refractive index of pbrt-v4's named glasses at 587.6 nm (the d line): what an RGB
/// render uses. pbrt-v4's `glass-F5`, `-F10` and `-F11` are Schott's SF5, SF10 and SF11.
pub fn glass_ior(name: &str) -> Option<f64> {
    Some(match name {
        "glass-BK7" => 1.5168,
        "glass-BAF10" => 1.6700,
        "glass-FK51A" => 1.4866,
        "glass-LASF9" => 1.8503,
        "glass-F5" | "glass-SF5" => 1.6727,
        "glass-F10" | "glass-SF10" => 1.7283,
        "glass-F11" | "glass-SF11" => 1.7847,
        "fused-silica" | "glass-fused-silica" => 1.4585,
        _ => return None,
    })
}

/// Sellmeier's coefficients of a named glass, `n^2 = 1 + sum B_i l^2 / (l^2 - C_i)` with
/// `l` in micrometres: Schott's catalogue for its glasses, Malitson (1965) for fused
/// silica. (pbrt-v4's tables of these glasses agree with them to 5e-4.)
fn sellmeier(name: &str) -> Option<([f64; 3], [f64; 3])> {
    Some(match name {
        "glass-BK7" => (
            [1.03961212, 0.231792344, 1.01046945],
            [0.00600069867, 0.0200179144, 103.560653],
        ),
        "glass-BAF10" => (
            [1.5851495, 0.143559385, 1.08521269],
            [0.00926681282, 0.0424489805, 105.613573],
        ),
        "glass-FK51A" => (
            [0.971247817, 0.216901417, 0.904651666],
            [0.00472301995, 0.0153575612, 168.68133],
        ),
        "glass-LASF9" => (
            [2.00029547, 0.298926886, 1.80691843],
            [0.0121426017, 0.0538736236, 156.530829],
        ),
        "glass-F5" | "glass-SF5" => (
            [1.52481889, 0.187085527, 1.42729015],
            [0.011254756, 0.0588995392, 129.141675],
        ),
        "glass-F10" | "glass-SF10" => (
            [1.62153902, 0.256287842, 1.64447552],
            [0.0122241457, 0.0595736775, 147.468793],
        ),
        "glass-F11" | "glass-SF11" => (
            [1.73759695, 0.313747346, 1.89878101],
            [0.013188707, 0.0623068142, 155.23629],
        ),
        "fused-silica" | "glass-fused-silica" => (
            [0.6961663, 0.4079426, 0.8974794],
            [
                0.0684043 * 0.0684043,
                0.1162414 * 0.1162414,
                9.896161 * 9.896161,
            ],
        ),
        _ => return None,
    })
}

/// A named glass's index at each nm from 360 to 830, as (nm, index) pairs: the spectrum
/// the spectral mode disperses light by. `None` for a name that is not a glass.
pub fn glass_index_spectrum(name: &str) -> Option<Vec<[f64; 2]>> {
    let (b, c) = sellmeier(name)?;
    Some(
        (360..=830)
            .map(|nm| {
                let l2 = (nm as f64 / 1000.0).powi(2);
                let n2 = 1.0 + (0..3).map(|i| b[i] * l2 / (l2 - c[i])).sum::<f64>();
                [nm as f64, n2.sqrt()]
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blackbodies_run_from_red_to_blue() {
        let warm = blackbody_rgb(2700.0);
        let cool = blackbody_rgb(10000.0);
        assert!(warm[0] > warm[2] && cool[2] > cool[0], "{warm:?} {cool:?}");
        let d = blackbody_rgb(6504.0);
        // Near white at D65's temperature.
        assert!((d[0] / d[2] - 1.0).abs() < 0.25, "{d:?}");
    }

    #[test]
    fn named_glasses_disperse_and_their_rgb_index_is_the_d_lines() {
        for name in [
            "glass-BK7",
            "glass-BAF10",
            "glass-FK51A",
            "glass-LASF9",
            "glass-F5",
            "glass-F10",
            "glass-F11",
            "fused-silica",
        ] {
            let n = glass_index_spectrum(name).unwrap();
            let at = |nm: f64| sampled(&n.iter().map(|p| (p[0], p[1])).collect::<Vec<_>>(), nm);
            let d = glass_ior(name).unwrap();
            assert!(
                (at(587.56) - d).abs() < 2e-4,
                "{name}: {} vs {d}",
                at(587.56)
            );
            // Normal dispersion: blue bends more than red, by an Abbe-number-like amount.
            let spread = at(450.0) - at(650.0);
            assert!(spread > 0.004 && spread < 0.06, "{name}: {spread}");
        }
        // Schott's catalogue values of BK7 (n_F at 486.1 nm, n_C at 656.3 nm).
        let bk7 = glass_index_spectrum("glass-BK7").unwrap();
        let at = |nm: f64| sampled(&bk7.iter().map(|p| (p[0], p[1])).collect::<Vec<_>>(), nm);
        assert!((at(486.13) - 1.52238).abs() < 1e-4 && (at(656.27) - 1.51432).abs() < 1e-4);
        assert!(glass_index_spectrum("metal-Au-eta").is_none());
    }

    #[test]
    fn spectrum_files_are_read_with_their_comments_and_checked() {
        let p = read_spd("# gold\n400 1.5\n500 1.0 # mid\n600 0.5\n700 0.2\n").unwrap();
        assert_eq!(p.len(), 4);
        assert_eq!(index_rgb(&p), [0.35, 0.75, 1.25]);
        for (text, want) in [
            ("400 1\n500", "3 numbers"),
            ("400 1\n400 2\n", "line 2: wavelength 400 does not increase"),
            ("400 x\n", "line 1: `x`"),
            ("", "0 numbers"),
        ] {
            let e = read_spd(text).err().unwrap();
            assert!(e.contains(want), "{want:?} not in {e:?}");
        }
    }

    #[test]
    fn flat_reflectance_is_grey() {
        let c = reflectance_rgb(&[(360.0, 0.5), (830.0, 0.5)]);
        for v in c {
            assert!((v - 0.5).abs() < 1e-6, "{c:?}");
        }
        // Flat from 400 to 700 nm only: 0 beyond, as pbrt-v4 reads it, so its blue loses
        // the violet below 400 nm (where end values would have kept it grey).
        let c = reflectance_rgb(&[(400.0, 0.5), (700.0, 0.5)]);
        assert!(
            c[2] < 0.499 && c.iter().all(|&v| (v - 0.5).abs() < 0.01),
            "{c:?}"
        );
    }
}
