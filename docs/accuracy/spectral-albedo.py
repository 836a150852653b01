#!/usr/bin/env python3
"""How far an RGB product parts from a spectral render for a coated diffuse body.

pbrt-v4 renders spectrally: an RGB reflectance becomes a smooth spectrum (Jakob and Hanika
2019: s(l) = sigmoid of a quadratic in l), and the film integrates each wavelength against
the CIE observer. A coated diffuse layer's albedo is nonlinear in its base reflectance r
(its internal reflections give F0 + (1 - F0) r (1 - fi) / (1 - r fi)), so the albedo of the
spectrum, seen through the observer, is not the albedo of the RGB triple, and at r = 1 the
difference is large: the spectrum of an RGB 1 is below 1 at most wavelengths.

Approximations, stated: the CIE 1931 matching functions are Wyman, Sloan and Shirley's
(2013) multi-lobe fit, not the table; D65 is a 6504 K blackbody; the sigmoid is fitted here
by least squares (not pbrt-v4's table); the layer is the smooth-coat, normal-incidence
formula. Needs numpy and scipy. Writes its findings to stdout:

    python3 docs/accuracy/spectral-albedo.py > docs/accuracy/spectral-albedo.txt
"""
import numpy as np
from scipy.optimize import least_squares

lam = np.arange(360.0, 831.0, 1.0)


def lobe(l, mu, s1, s2):
    s = np.where(l < mu, s1, s2)
    return np.exp(-0.5 * ((l - mu) / s) ** 2)


xbar = 1.056 * lobe(lam, 599.8, 37.9, 31.0) + 0.362 * lobe(lam, 442.0, 16.0, 26.7) \
    - 0.065 * lobe(lam, 501.1, 20.4, 26.2)
ybar = 0.821 * lobe(lam, 568.8, 46.9, 40.5) + 0.286 * lobe(lam, 530.9, 16.3, 31.1)
zbar = 1.217 * lobe(lam, 437.0, 11.8, 36.0) + 0.681 * lobe(lam, 459.0, 26.0, 13.8)
H, C, K = 6.626e-34, 2.998e8, 1.381e-23
metres = lam * 1e-9
illuminant = 1.0 / (metres ** 5 * (np.exp(H * C / (metres * K * 6504.0)) - 1.0))
XYZ_TO_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                        [-0.9692660, 1.8760108, 0.0415560],
                        [0.0556434, -0.2040259, 1.0572252]])


def rgb_raw(spectrum):
    xyz = [np.sum(illuminant * spectrum * cmf) for cmf in (xbar, ybar, zbar)]
    return XYZ_TO_SRGB @ np.array(xyz) / np.sum(illuminant * ybar)


WHITE = rgb_raw(np.ones_like(lam))


def rgb(spectrum):
    """The linear sRGB a reflectance spectrum is seen as, white balanced to 1."""
    return rgb_raw(spectrum) / WHITE


def sigmoid_spectrum(c):
    x = (lam - 360.0) / (830.0 - 360.0)
    p = c[0] * x * x + c[1] * x + c[2]
    return 0.5 + p / (2.0 * np.sqrt(1.0 + p * p))


def fit(target):
    r = least_squares(lambda c: rgb(sigmoid_spectrum(c)) - target, [0.0, 0.0, 0.0])
    return sigmoid_spectrum(r.x)


def fresnel(cos_i, eta):
    if cos_i < 0.0:
        eta, cos_i = 1.0 / eta, -cos_i
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    if sin2_t >= 1.0:
        return 1.0
    cos_t = np.sqrt(1.0 - sin2_t)
    r_par = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    return 0.5 * (r_par ** 2 + r_perp ** 2)


F0 = fresnel(1.0, 1.5)
cosines = (np.arange(20000) + 0.5) / 20000
FI = sum(fresnel(-c, 1.5) * 2.0 * c for c in cosines) / len(cosines)


def coated_albedo(r):
    return F0 + (1.0 - F0) * r * (1.0 - FI) / (1.0 - r * FI)


print("coated diffuse albedo (smooth coat, eta 1.5, normal incidence): RGB product / spectral")
for name, target in [("coffee's orange body", [1.0, 0.378676, 0.013473]),
                     ("coffee's grey", [0.578596] * 3)]:
    target = np.array(target)
    s = fit(target)
    product, spectral = coated_albedo(target), rgb(coated_albedo(s))
    ratio = product / spectral
    print(f"{name}: rgb {target.round(4).tolist()}, spectrum in "
          f"[{s.min():.3f}, {s.max():.3f}]; product {product.round(4).tolist()}, "
          f"spectral {spectral.round(4).tolist()}, ratio {ratio.round(3).tolist()}")
