#!/usr/bin/env python3
"""Independent virtual camera for one contact interface of a 1D granular chain.

Written from the physical description of the rig (Exp. Mech. 2014, "Experimental
Approach" and "Digital Image Processing") and the conventions page (now docs/model.md) only, without reading
beadfit's camera, synthesis or measurement code, so that beadfit's edge extraction
and calibration can be checked against frames it did not make itself.

Scene
-----
A halogen lamp behind tracing paper back-lights the chain; the camera looks at the
contact between bead n (left) and bead n+1 (right). Each sphere of radius R is a dark
disc on a bright background. Coordinates are in pixels of the object plane (pixel size
`pixel_m`, 47.15 um): column j spans x in [j, j+1) (its centre is j + 0.5), row r
spans y in [r, r+1), row 0 at the top, x increasing toward the wall (to the right).
The chain axis is the horizontal line y = contact_row_px (63..66: at or just below
the bottom of the 64-row frame), so row r sits at height h = (contact_row_px - y) *
pixel_m above the axis, row 0 about 3 mm up. At rest the beads touch at
x = contact_column_px; bead n's centre is at contact_column_px - R/pixel_m +
u_n/pixel_m, bead n+1's at contact_column_px + R/pixel_m + u_{n+1}/pixel_m, with u
the displacement from rest in metres, positive toward the wall. At height h a sphere
centred at c covers the chord [c - sqrt(R^2 - h^2), c + sqrt(R^2 - h^2)], so each row
reads dark | bright gap | dark, the gap widest in the top rows (about 20 px at row 0).
Overlapping shadows (u_n > u_{n+1}) simply merge.

Image formation (per frame)
---------------------------
1. Scene transmittance T(x, y) = 1 in the open background, `shadow_level` (stray
   light, default 0.05) inside a shadow.
2. Optical blur: isotropic Gaussian PSF of standard deviation `blur_px` (default 1.1),
   followed by integration over the pixel area (100 % fill factor). Both are done
   exactly in x (the double antiderivative of the Gaussian, x Phi(x/s) + s phi(x/s),
   evaluated at pixel boundaries) and by a midpoint quadrature in y over sub-rows
   spaced min(blur_px/3, 0.5) px (1/32 px for blur_px < 0.1) against the row kernel
   Phi((r+1-y)/s) - Phi((r-y)/s); the quadrature error is below exp(-2 pi^2 9), far
   under 1e-6 px. blur_px = 0 gives the sharp, area-integrated image.
3. Exposure: the image is averaged over `exposure_samples` (4) instants spread
   uniformly (midpoints) over an exposure window of `exposure_s` (4.5 us) centred on
   the frame's time stamp (motion blur).
4. Illumination: a smooth field applied in the image plane (lamp non-uniformity
   plus lens vignetting), fixed per recording and evaluated at pixel centres:
   V = (1 - vignette * rho^2) * (1 + gradient * ((x - W/2) cos(theta)
   + (y - H/2) sin(theta)) / (W/2)), rho = distance from the vignetting centre
   divided by the frame's half diagonal; defaults vignette 0.06, gradient 0.03,
   theta and the centre drawn per recording.
5. Photons: mean electrons = bright_fraction * full_well_e * V * T_blurred *
   f_k, with full_well_e = 12000 and bright_fraction = 0.88 (the open background
   at V = 1 sits at 88 % of full scale, the gap at about 80-90 %);
   f_k = max(1 + flicker * z_k, 0), z_k ~ N(0, 1) independent per frame (white lamp
   flicker, default 0.2 % rms, multiplicative, shared by all pixels of the frame).
6. Shot noise: electrons ~ Poisson(mean). Gain = (2^bits - 1) / full_well_e DN per
   electron (full well = full scale). Read noise: Gaussian, `read_noise_dn` (2.5) in
   DN of an 8-bit scale (1 DN_8 = full_well_e / 255 electrons), rescaled for 16-bit
   output so the camera physics does not change with the bit depth; likewise
   `black_level_dn` (0). DN = round(black + gain * electrons + read), clipped to
   [0, 2^bits - 1]. 8-bit output by default, 16-bit optional (big-endian PNG samples).

Random draws
------------
numpy.random.default_rng(seed), in this order: (1) contact_column_px ~ U[26, 38),
(2) contact_row_px ~ U[63, 66), (3) theta ~ U[0, 2 pi), (4, 5) vignetting centre
x, y ~ W/2 + U[-8, 8), H/2 + U[-8, 8) px. All five are always drawn; a value given
explicitly replaces its draw (so fixing one does not shift the others). Then (6) the
flicker z_k for all frames in ascending frame index (one normal each), then per frame
in ascending index (7) the Poisson image (H x W, row-major) and (8) the read-noise
image (H x W normals). With noise disabled, (6)-(8) are not drawn.

Output
------
A folder with `frame_<index>.png` per frame (index = the frame's integer number,
negative before the trigger: frame_-0012.png, frame_0000.png, frame_0123.png;
the zero padding to 4 digits is cosmetic), `recording.toml` with exactly
`frame_rate = <float>`, `trigger_frame = <int>` (frame i is at time
(i - trigger_frame) / frame_rate from the trigger) and `exposure_s = <float>` (the
exposure window, centred on the frame time, as a camera states it), and `render.json` with every
camera parameter, the seed, the resolved draws and the per-frame flicker factors.
The folder is written to a temporary directory next to it, then renamed.

CLI: `python3 render_frames.py --traces traces.csv --interface n --out DIR` renders
the frames at the rows of a chain_traces.py CSV (time column = time from the
trigger, trigger_frame = 0, index = round(time * fps)); `--check` is a self-test;
`--measure DIR` runs this file's own edge estimator on a recording.
"""

from __future__ import annotations

import os

# Small matrices: a multi-threaded BLAS only loses here (and thrashes on a busy
# machine); respect an explicit setting.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import shutil
import struct
import sys
import tempfile
import time
import zlib

import numpy as np
from scipy.special import ndtr

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover
    tomllib = None

CAMERA_DEFAULTS = {
    "pixel_m": 47.15e-6,          # object-plane pixel size, m
    "width_px": 64,
    "height_px": 64,
    "radius_m": 9.525e-3,         # bead radius, m
    "blur_px": 1.1,               # Gaussian PSF sigma, px
    "exposure_s": 4.5e-6,         # exposure window, centred on the frame time stamp
    "exposure_samples": 4,        # instants averaged over the exposure window
    "full_well_e": 12000.0,       # electrons at full scale
    "bright_fraction": 0.88,      # open background at V = 1, fraction of full well
    "shadow_level": 0.05,         # transmittance inside a shadow (stray light)
    "vignette": 0.06,             # fractional fall-off at the half diagonal
    "gradient": 0.03,             # fractional illumination change centre -> edge
    "gradient_angle_rad": None,   # drawn U[0, 2 pi) if None
    "vignette_center_x_px": None,  # drawn W/2 + U[-8, 8) if None
    "vignette_center_y_px": None,  # drawn H/2 + U[-8, 8) if None
    "read_noise_dn": 2.5,         # Gaussian read noise, DN of an 8-bit scale
    "black_level_dn": 0.0,        # offset, DN of an 8-bit scale
    "flicker": 0.002,             # rms multiplicative lamp flicker, independent per frame
    "bits": 8,                    # 8 or 16
    "contact_column_px": None,    # drawn U[26, 38) if None
    "contact_row_px": None,       # drawn U[63, 66) if None
    "noise": True,                # False: noise-free (flicker, shot, read all off)
    "sub_row_px": None,           # y quadrature spacing; None = automatic
}

COLUMN_RANGE = (26.0, 38.0)
ROW_RANGE = (63.0, 66.0)
VIGNETTE_CENTER_JITTER = 8.0


# ----------------------------------------------------------------------------- camera

def resolve_camera(params=None, seed=None, rng=None):
    """Fill defaults and draw the per-recording quantities (draws (1)-(5)).

    Returns (cam, rng): cam is a plain dict of every parameter, rng the generator
    positioned after the five draws (for the flicker and noise that follow)."""
    cam = dict(CAMERA_DEFAULTS)
    for key, val in (params or {}).items():
        if key not in CAMERA_DEFAULTS:
            raise ValueError(f"unknown camera parameter {key!r}")
        if val is not None:
            cam[key] = val
    if rng is None:
        rng = np.random.default_rng(seed)
    cam["seed"] = seed
    W, H = int(cam["width_px"]), int(cam["height_px"])
    draws = [
        ("contact_column_px", rng.uniform(*COLUMN_RANGE)),
        ("contact_row_px", rng.uniform(*ROW_RANGE)),
        ("gradient_angle_rad", rng.uniform(0.0, 2.0 * math.pi)),
        ("vignette_center_x_px", W / 2 + rng.uniform(-VIGNETTE_CENTER_JITTER, VIGNETTE_CENTER_JITTER)),
        ("vignette_center_y_px", H / 2 + rng.uniform(-VIGNETTE_CENTER_JITTER, VIGNETTE_CENTER_JITTER)),
    ]
    given = dict((k, params.get(k) if params else None) for k, _ in draws)
    for key, val in draws:
        cam[key] = float(given[key]) if given[key] is not None else float(val)
    cam["drawn"] = [k for k, _ in draws if given[k] is None]
    validate_camera(cam)
    return cam, rng


def validate_camera(cam):
    if cam["bits"] not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {cam['bits']!r}")
    for key in ("pixel_m", "radius_m", "full_well_e"):
        if not cam[key] > 0:
            raise ValueError(f"{key} must be positive, got {cam[key]!r}")
    for key in ("blur_px", "exposure_s", "read_noise_dn", "flicker", "black_level_dn"):
        if not cam[key] >= 0:
            raise ValueError(f"{key} must be >= 0, got {cam[key]!r}")
    if not 0 <= cam["shadow_level"] < 1:
        raise ValueError(f"shadow_level must be in [0, 1), got {cam['shadow_level']!r}")
    if not 0 < cam["bright_fraction"] <= 1:
        raise ValueError(f"bright_fraction must be in (0, 1], got {cam['bright_fraction']!r}")
    if int(cam["exposure_samples"]) < 1:
        raise ValueError("exposure_samples must be >= 1")


def full_scale(cam):
    return float(2 ** int(cam["bits"]) - 1)


def gain_dn_per_e(cam):
    return full_scale(cam) / float(cam["full_well_e"])


def illumination(cam):
    """Smooth illumination/vignetting field V at the pixel centres, shape (H, W)."""
    W, H = int(cam["width_px"]), int(cam["height_px"])
    x = np.arange(W) + 0.5
    y = np.arange(H) + 0.5
    X, Y = np.meshgrid(x, y)
    half_diag2 = (W / 2) ** 2 + (H / 2) ** 2
    rho2 = ((X - cam["vignette_center_x_px"]) ** 2 + (Y - cam["vignette_center_y_px"]) ** 2) / half_diag2
    th = cam["gradient_angle_rad"]
    lin = ((X - W / 2) * math.cos(th) + (Y - H / 2) * math.sin(th)) / (W / 2)
    return (1.0 - cam["vignette"] * rho2) * (1.0 + cam["gradient"] * lin)


def sub_rows(cam):
    """Sub-row centres y_s and the row weights K[r, s] (rows x sub-rows)."""
    H = int(cam["height_px"])
    s = float(cam["blur_px"])
    if cam.get("sub_row_px"):
        h = float(cam["sub_row_px"])
    else:
        h = min(s / 3.0, 0.5) if s >= 0.1 else 1.0 / 32.0
    margin = 8.0 * s + 1.0
    n = int(math.ceil((H + 2 * margin) / h))
    y0 = -margin
    ys = y0 + (np.arange(n) + 0.5) * h
    r = np.arange(H)[:, None]
    if s > 0:
        K = (ndtr((r + 1 - ys[None, :]) / s) - ndtr((r - ys[None, :]) / s)) * h
    else:
        K = ((ys[None, :] >= r) & (ys[None, :] < r + 1)).astype(float) * h
    K[K < 1e-30] = 0.0  # no denormals (slow), weights this small are nothing
    keep = np.any(K > 1e-18, axis=0)
    return ys[keep], K[:, keep], h


class Geometry:
    """Precomputed sub-row chords and kernels for one camera."""

    def __init__(self, cam):
        self.cam = cam
        self.W = int(cam["width_px"])
        self.H = int(cam["height_px"])
        self.sigma = float(cam["blur_px"])
        self.p = float(cam["pixel_m"])
        self.R = float(cam["radius_m"])
        self.ys, self.K, self.h = sub_rows(cam)
        hgt = (cam["contact_row_px"] - self.ys) * self.p  # height above the axis, m
        self.chord = np.sqrt(np.maximum(self.R**2 - hgt**2, 0.0)) / self.p  # px
        self.jb = np.arange(self.W + 1, dtype=float)  # pixel boundaries
        self.V = illumination(cam)

    def _G(self, u):
        """Double antiderivative of the Gaussian: integral of Phi(x/s) from -inf to u."""
        s = self.sigma
        if s <= 0:
            return np.maximum(u, 0.0)
        z = np.clip(u / s, -30.0, 30.0)
        g = u * ndtr(z) + s * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
        # exact limits beyond 30 sigma; also keeps denormals (very slow BLAS) out
        g[z <= -30.0] = 0.0
        big = z >= 30.0
        g[big] = u[big]
        return g

    def _rise(self, e):
        """Pixel integrals of the blurred rising step at e: int_j^{j+1} Phi((x-e)/s) dx.

        e: (B, S) edge positions, px. Returns (B, S, W)."""
        g = self._G(self.jb[None, None, :] - e[:, :, None])
        return g[:, :, 1:] - g[:, :, :-1]

    def open_fraction(self, uL, uR):
        """Blurred, pixel-integrated open (unshadowed) fraction, shape (B, H, W).

        uL, uR: displacements of the left and right bead, metres, shape (B,)."""
        uL = np.atleast_1d(np.asarray(uL, float))
        uR = np.atleast_1d(np.asarray(uR, float))
        c0 = float(self.cam["contact_column_px"])
        cL = c0 - self.R / self.p + uL / self.p
        cR = c0 + self.R / self.p + uR / self.p
        ch = self.chord[None, :]
        aL = cL[:, None] - ch
        bL = cL[:, None] + ch
        aR = cR[:, None] - ch
        bR = cR[:, None] + ch
        aR_eff = np.maximum(aR, bL)  # an empty gap when the shadows overlap
        out = self._rise(bL) - self._rise(aR_eff)
        far = 12.0 * self.sigma + 2.0
        if np.max(aL) > -far:  # the left bead's far edge reaches the frame
            out += 1.0 - self._rise(aL)
        if np.min(bR) < self.W + far:
            out += self._rise(bR)
        # rows = K @ sub-rows, as one GEMM over all frames and columns
        B, S, W = out.shape
        rows = self.K @ out.transpose(1, 0, 2).reshape(S, B * W)
        return rows.reshape(self.H, B, W).transpose(1, 0, 2)

    def mean_electrons(self, uL, uR):
        """Noise-free mean electrons per pixel for bead displacements (B, S) or (B,):
        the S exposure instants are averaged. Returns (B, H, W)."""
        uL = np.asarray(uL, float)
        uR = np.asarray(uR, float)
        if uL.ndim == 1:
            uL = uL[:, None]
            uR = uR[:, None]
        B, S = uL.shape
        opn = self.open_fraction(uL.reshape(-1), uR.reshape(-1)).reshape(B, S, self.H, self.W).mean(axis=1)
        s = float(self.cam["shadow_level"])
        q = float(self.cam["bright_fraction"]) * float(self.cam["full_well_e"])
        return q * self.V[None] * (s + (1.0 - s) * opn)


def exposure_offsets(cam):
    """Instants within the exposure window, relative to the frame time stamp, s."""
    n = int(cam["exposure_samples"])
    tau = float(cam["exposure_s"])
    if tau == 0 or n == 1:
        return np.zeros(1)
    return tau * ((np.arange(n) + 0.5) / n - 0.5)


def to_dn(cam, electrons, rng=None):
    """Electrons (H, W) -> DN; with rng: Poisson shot noise and read noise (draws (7),(8))."""
    fs = full_scale(cam)
    g = gain_dn_per_e(cam)
    scale8 = fs / 255.0
    black = float(cam["black_level_dn"]) * scale8
    if rng is not None:
        e = rng.poisson(np.maximum(electrons, 0.0)).astype(float)
        read = rng.normal(0.0, float(cam["read_noise_dn"]) * scale8, size=electrons.shape)
        dn = black + g * e + read
    else:
        dn = black + g * electrons
    return np.clip(np.rint(dn), 0.0, fs)


# ----------------------------------------------------------------------------- PNG

def _png_chunk(tag, data):
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def png_bytes(img, bits):
    """Grayscale PNG (colour type 0) of a 2-D integer array; 16-bit samples big-endian."""
    img = np.asarray(img)
    if img.ndim != 2:
        raise ValueError("png_bytes needs a 2-D array")
    h, w = img.shape
    top = 2**bits - 1
    if img.min() < 0 or img.max() > top:
        raise ValueError(f"sample outside 0..{top}")
    if bits == 8:
        raw = img.astype(np.uint8)
    elif bits == 16:
        raw = img.astype(">u2")
    else:
        raise ValueError("bits must be 8 or 16")
    rows = raw.reshape(h, -1).view(np.uint8).reshape(h, -1)
    scan = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter 0
    ihdr = struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr)
            + _png_chunk(b"IDAT", zlib.compress(scan, 6)) + _png_chunk(b"IEND", b""))


def read_png(path):
    """Read an 8- or 16-bit grayscale, non-interlaced PNG (all five filter types)."""
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos = 8
    idat = []
    w = h = bits = None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        tag = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        if zlib.crc32(tag + body) & 0xFFFFFFFF != crc:
            raise ValueError(f"{path}: bad CRC in {tag!r}")
        if tag == b"IHDR":
            w, h, bits, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if ctype != 0 or interlace != 0 or bits not in (8, 16):
                raise ValueError(f"{path}: only 8/16-bit grayscale non-interlaced PNGs are read")
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
        pos += 12 + n
    bpp = bits // 8
    stride = w * bpp
    raw = zlib.decompress(b"".join(idat))
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    for r in range(h):
        f = raw[r * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, stride, r * (stride + 1) + 1).astype(np.int32)
        cur = np.zeros(stride, np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 0xFF
        else:
            for i in range(stride):
                a = cur[i - bpp] if i >= bpp else 0
                b = prev[i]
                c = prev[i - bpp] if i >= bpp else 0
                if f == 1:
                    pr = a
                elif f == 3:
                    pr = (a + b) // 2
                elif f == 4:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    pr = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                else:
                    raise ValueError(f"{path}: bad filter {f}")
                cur[i] = (line[i] + pr) & 0xFF
        out[r] = cur
        prev = cur
    if bits == 8:
        return out.astype(np.int64)
    return out.reshape(h, w, 2).astype(np.int64) @ np.array([256, 1])


def frame_name(index):
    return "frame_" + ("-" if index < 0 else "") + f"{abs(int(index)):04d}.png"


# ----------------------------------------------------------------------------- recording

def replace_dir(tmp, out_dir, parent):
    """Put the finished directory `tmp` (in `parent`) at `out_dir` by renames, so that
    `out_dir` is never a half-written directory: an existing one is moved aside first and
    removed after."""
    os.chmod(tmp, 0o755)
    if os.path.exists(out_dir):
        old = tempfile.mkdtemp(prefix="." + os.path.basename(out_dir) + ".old.", dir=parent)
        os.rename(out_dir, os.path.join(old, "x"))
        os.rename(tmp, out_dir)
        shutil.rmtree(old)
    else:
        os.rename(tmp, out_dir)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def render_recording(out_dir, frame_indices, trigger_frame, frame_rate, displacement,
                     params=None, seed=None, meta=None, overwrite=False, chunk=32):
    """Render and write one recording.

    frame_indices: integer frame numbers (any order; rendered ascending).
    displacement(t) -> (u_left, u_right): vectorised, t = time from the trigger in s
    (label time (i - trigger_frame)/frame_rate plus the exposure offsets), metres.
    Returns the render metadata (also written to render.json)."""
    t_start = time.perf_counter()
    idx = np.array(sorted(int(i) for i in frame_indices), dtype=np.int64)
    if idx.size == 0:
        raise ValueError("no frames to render")
    if len(set(idx.tolist())) != idx.size:
        raise ValueError("duplicate frame index")
    if not frame_rate > 0:
        raise ValueError("frame_rate must be positive")
    if seed is None:  # record a seed so that the camera's truth can be reproduced
        seed = int(np.random.default_rng().integers(0, 2**63 - 1))
    cam, rng = resolve_camera(params, seed)
    if cam["exposure_s"] > 1.0 / frame_rate * (1 + 1e-12):
        raise ValueError("exposure_s exceeds the frame period")
    geo = Geometry(cam)
    offs = exposure_offsets(cam)
    t_label = (idx - int(trigger_frame)) / float(frame_rate)
    noise = bool(cam["noise"])
    if noise and cam["flicker"] > 0:
        z = rng.standard_normal(idx.size)  # draw (6)
        flick = np.maximum(1.0 + float(cam["flicker"]) * z, 0.0)
    elif noise:
        rng.standard_normal(idx.size)  # keep the stream independent of flicker = 0
        flick = np.ones(idx.size)
    else:
        flick = np.ones(idx.size)

    out_dir = os.path.abspath(out_dir)
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    if os.path.exists(out_dir) and not overwrite:
        raise FileExistsError(f"{out_dir} exists (use overwrite)")
    tmp = tempfile.mkdtemp(prefix="." + os.path.basename(out_dir) + ".", suffix=".tmp", dir=parent)
    try:
        bits = int(cam["bits"])
        for start in range(0, idx.size, chunk):
            sl = slice(start, min(start + chunk, idx.size))
            tt = t_label[sl][:, None] + offs[None, :]
            uL, uR = displacement(tt.reshape(-1))
            uL = np.asarray(uL, float).reshape(tt.shape)
            uR = np.asarray(uR, float).reshape(tt.shape)
            el = geo.mean_electrons(uL, uR)
            for k in range(el.shape[0]):
                i = start + k
                img = to_dn(cam, el[k] * flick[i], rng if noise else None)
                with open(os.path.join(tmp, frame_name(idx[i])), "wb") as fh:
                    fh.write(png_bytes(img.astype(np.int64), bits))
        with open(os.path.join(tmp, "recording.toml"), "w") as fh:
            fh.write(f"frame_rate = {float(frame_rate)!r}\ntrigger_frame = {int(trigger_frame)}\n"
                     f"exposure_s = {float(cam['exposure_s'])!r}\n")
        info = {
            "generator": "studies/independent/render_frames.py",
            "camera": {k: v for k, v in cam.items() if k != "drawn"},
            "drawn_parameters": cam["drawn"],
            "random_draw_order": [
                "contact_column_px ~ U[26,38)", "contact_row_px ~ U[63,66)",
                "gradient_angle_rad ~ U[0,2pi)", "vignette_center_x_px ~ W/2+U[-8,8)",
                "vignette_center_y_px ~ H/2+U[-8,8)",
                "flicker z_k ~ N(0,1), all frames ascending (if noise)",
                "per frame ascending: Poisson(H x W), then read noise N(0,1)*sd (H x W) (if noise)"],
            "derived": {
                "gain_dn_per_e": gain_dn_per_e(cam),
                "full_scale_dn": full_scale(cam),
                "bright_electrons_at_V1": cam["bright_fraction"] * cam["full_well_e"],
                "read_noise_e": cam["read_noise_dn"] * cam["full_well_e"] / 255.0,
                "read_noise_dn_output": cam["read_noise_dn"] * full_scale(cam) / 255.0,
                "exposure_offsets_s": offs,
                "sub_row_spacing_px": geo.h,
                "illumination_min_max": [float(geo.V.min()), float(geo.V.max())],
            },
            "conventions": {
                "pixels": "column j spans x in [j, j+1) px (centre j+0.5), row r spans y in [r, r+1), row 0 on top",
                "x": "along the chain, positive toward the wall (to the right)",
                "geometry": "bead n centre at contact_column_px - R/p + u_n/p, bead n+1 at "
                            "contact_column_px + R/p + u_{n+1}/p; chain axis at y = contact_row_px",
                "time": "frame i at (i - trigger_frame)/frame_rate from the trigger; exposure centred on it",
                "flicker": "independent per frame, multiplicative, f_k = max(1 + flicker*z_k, 0)",
            },
            "frame_rate": float(frame_rate),
            "trigger_frame": int(trigger_frame),
            "frame_indices": idx,
            "flicker_factors": flick,
            "meta": meta or {},
            "render_seconds": time.perf_counter() - t_start,
        }
        with open(os.path.join(tmp, "render.json"), "w") as fh:
            json.dump(_jsonable(info), fh, indent=1)
            fh.write("\n")
        replace_dir(tmp, out_dir, parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return info


def load_recording(path):
    """Frames of a recording folder: (indices, times from trigger, stack (F, H, W) float)."""
    with open(os.path.join(path, "recording.toml"), "rb") as fh:
        if tomllib is not None:
            rec = tomllib.load(fh)
        else:  # minimal fallback
            rec = {}
            for line in fh.read().decode().splitlines():
                if "=" in line:
                    k, v = (s.strip() for s in line.split("=", 1))
                    rec[k] = float(v) if k == "frame_rate" else int(v)
    fps = float(rec["frame_rate"])
    trig = int(rec["trigger_frame"])
    idx = []
    for name in os.listdir(path):
        if name.startswith("frame_") and name.endswith(".png"):
            idx.append(int(name[6:-4]))
    idx.sort()
    stack = np.stack([read_png(os.path.join(path, frame_name(i))) for i in idx]).astype(float)
    return np.array(idx), (np.array(idx) - trig) / fps, stack


# ----------------------------------------------------------------------------- estimators

def moment_edges(n_img, rows=range(32)):
    """Edges from the open fraction n (..., H, W) by the zeroth and first moments.

    For a gap (xL, xR) blurred by any symmetric PSF and area-integrated, the row's
    light sum is W = xR - xL and its centroid is C = (xL + xR)/2 (exact up to the
    frame's truncation), whatever the overlap of the two blurred edges. Returns
    per-row xL, xR (..., len(rows)) in px (column j centre = j + 0.5)."""
    n = np.asarray(n_img, float)[..., list(rows), :]
    return _windowed_moments(n, 1.0)


def _windowed_moments(n, win):
    x = np.arange(n.shape[-1]) + 0.5
    m = n * win
    Wd = m.sum(axis=-1)
    C = (m * x).sum(axis=-1) / Wd
    return C - Wd / 2, C + Wd / 2


def exact_edges(images, flat, dark, rows=range(32)):
    """Row-averaged edges with known flat (open) and dark (shadow) calibration images."""
    n = (np.asarray(images, float) - dark) / (flat - dark)
    xl, xr = moment_edges(n, rows)
    return xl.mean(axis=-1), xr.mean(axis=-1), xl, xr


def _poly_design(X, Y, W, H):
    x = (X - W / 2) / (W / 2)
    y = (Y - H / 2) / (H / 2)
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y, x**3, x * x * y, x * y * y, y**3], axis=-1)


def _erode_cols(mask, k):
    out = mask.copy()
    for d in range(1, k + 1):
        out[:, d:] &= mask[:, :-d]
        out[:, :-d] &= mask[:, d:]
    return out


def crude_edges(stack, rows=range(32), erode=4, expand=None, band=None):
    """Row-averaged edges from a recording alone (no calibration frames).

    Shadow level D: a cubic surface in (x, y) fitted to the shadow pixels pooled over
    frames, a pixel counting as shadow in a frame when its column lies more than
    `band` px outside that frame's lit columns (the gap is widest in the top rows, so
    every lit pixel lies within the top rows' gap). Open level: kappa_t * D (stray
    light follows the same illumination), kappa_t the median ratio frame / D over the
    frame's bright plateau (above 80 %, `erode` px from its ends, mean); the flicker
    is kappa_t / median(kappa_t). Then the moment estimator of `moment_edges` over
    each frame's own gap (above the mid level) widened by `expand` px. `band` and
    `expand` default to 5 blur sigmas (+2, +1 px), sigma judged from the 10-90 % width
    of the top rows' edges (median over frames). Returns xL, xR (F,) in px, NaN in
    frames where the gap reaches the side of the frame (a bead has left the view)."""
    stack = np.asarray(stack, float)
    F, H, W = stack.shape
    lo, hi = np.percentile(stack[: min(F, 50)], [1, 99])
    mid = (lo + hi) / 2
    if band is None or expand is None:
        # blur scale: pixels between the 10 % and 90 % levels per edge ~ 2.56 sigma + 1
        top = stack[:, :8]
        trans = np.median(np.sum((top > lo + 0.1 * (hi - lo)) & (top < lo + 0.9 * (hi - lo)),
                                 axis=(1, 2))) / 16.0
        sig = max((trans - 1.0) / 2.56, 0.3)
        band = int(math.ceil(5 * sig)) + 2 if band is None else band
        expand = int(math.ceil(5 * sig)) + 1 if expand is None else expand
    lit_t = stack > mid
    lit_cols = np.any(lit_t, axis=1)  # (F, W)
    if not np.all(np.any(lit_cols, axis=1)):
        raise ValueError("crude_edges: a frame without a gap")
    j = np.arange(W)
    first = np.argmax(lit_cols, axis=1)
    last = W - 1 - np.argmax(lit_cols[:, ::-1], axis=1)
    shadow_cols = (j[None, :] < first[:, None] - band) | (j[None, :] > last[:, None] + band)
    shadow = shadow_cols[:, None, :] & (stack < lo + 0.2 * (hi - lo))
    cnt = shadow.sum(axis=0)
    if np.count_nonzero(cnt) < 50:
        raise ValueError("crude_edges: too few shadow pixels")
    dmean = np.where(cnt > 0, (stack * shadow).sum(axis=0) / np.maximum(cnt, 1), 0.0)
    X, Y = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    A = _poly_design(X, Y, W, H)
    use = cnt > 0
    wts = np.sqrt(cnt[use])
    coef, *_ = np.linalg.lstsq(A[use] * wts[:, None], dmean[use] * wts, rcond=None)
    D = A @ coef
    bright = np.zeros_like(lit_t)
    plateau = stack > lo + 0.8 * (hi - lo)
    for t in range(F):
        bright[t] = _erode_cols(plateau[t], erode)
    kappa_t = np.array([np.mean(stack[t][bright[t]] / D[bright[t]]) if bright[t].any() else np.nan
                        for t in range(F)])
    if np.all(np.isnan(kappa_t)):
        raise ValueError("crude_edges: no bright plateau")
    kappa_t = np.where(np.isnan(kappa_t), np.nanmedian(kappa_t), kappa_t)
    k0 = np.median(kappa_t)
    flick = kappa_t / k0
    n = (stack / (flick[:, None, None] * D[None]) - 1.0) / (k0 - 1.0)
    win = lit_t.copy()
    for d in range(1, expand + 1):
        win[..., d:] |= lit_t[..., :-d]
        win[..., :-d] |= lit_t[..., d:]
    rows = list(rows)
    xl, xr = _windowed_moments(n[:, rows], win[:, rows])
    xl, xr = xl.mean(axis=-1), xr.mean(axis=-1)
    # a gap reaching the frame's side: a bead has left the field of view
    gone = np.any(lit_t[:, rows, 0] | lit_t[:, rows, W - 1], axis=1)
    xl[gone] = np.nan
    xr[gone] = np.nan
    return xl, xr


# ----------------------------------------------------------------------------- self-check

def _expected_row_width(cam, r, uL, uR):
    """Row r's expected gap width (px): E over the row kernel of max(0, W(y))."""
    from scipy.integrate import quad
    p, R, s = cam["pixel_m"], cam["radius_m"], cam["blur_px"]
    sep = 2 * R / p + (uR - uL) / p

    def width(y):
        h = (cam["contact_row_px"] - y) * p
        ch = math.sqrt(max(R * R - h * h, 0.0)) / p
        return max(sep - 2 * ch, 0.0)

    if s > 0:
        def f(y):
            return width(y) * (ndtr((r + 1 - y) / s) - ndtr((r - y) / s))
        val, _ = quad(f, r - 10 * s, r + 1 + 10 * s, epsabs=1e-12, epsrel=1e-12, limit=200,
                      points=[r, r + 1])
        return val
    val, _ = quad(width, r, r + 1, epsabs=1e-12, epsrel=1e-12)
    return val


def run_check(tol=0.01, verbose=True):
    t0 = time.perf_counter()
    ok = True
    shifts = (0.3, -0.1)  # px: bead n, bead n+1
    configs = [
        dict(blur_px=1.1, contact_column_px=31.37, contact_row_px=64.2),
        dict(blur_px=1.1, contact_column_px=26.0, contact_row_px=63.0),
        dict(blur_px=1.1, contact_column_px=37.93, contact_row_px=65.9),
        dict(blur_px=0.0, contact_column_px=32.5, contact_row_px=64.0),
        dict(blur_px=2.5, contact_column_px=29.71, contact_row_px=64.6),
        dict(blur_px=0.4, contact_column_px=33.05, contact_row_px=63.7),
    ]
    print(f"render_frames --check: shifts of +{shifts[0]} px (bead n) and {shifts[1]} px (bead n+1), "
          f"moment estimator with flat/dark frames, rows 0..31, tolerance {tol} px")
    worst_shift = 0.0
    worst_abs = 0.0
    for cfg in configs:
        par = dict(cfg, noise=False, exposure_s=0.0)
        cam, _ = resolve_camera(par, seed=7)
        geo = Geometry(cam)
        p = cam["pixel_m"]
        uL1, uR1 = shifts[0] * p, shifts[1] * p
        img = geo.mean_electrons([0.0, uL1, -1.0, 5e-3], [0.0, uR1, 1.0, -5e-3])
        static, moved, flat, dark = img
        xl0, xr0, rl0, rr0 = exact_edges(static, flat, dark)
        xl1, xr1, rl1, rr1 = exact_edges(moved, flat, dark)
        dl, dr = xl1 - xl0, xr1 - xr0
        err = max(abs(dl - shifts[0]), abs(dr - shifts[1]))
        worst_shift = max(worst_shift, err)
        # absolute geometry, row by row, against an independent quadrature
        # The row sum W is exact for any PSF; the centroid is exact for a smooth image
        # only (blur >= ~0.7 px: the sampling error of a pixel-centre centroid is
        # ~exp(-2 pi^2 sigma^2)), so the centres are compared for those blurs only.
        abs_err = 0.0
        for (uL, uR, rl, rr) in ((0.0, 0.0, rl0, rr0), (uL1, uR1, rl1, rr1)):
            C = cam["contact_column_px"] + (uL + uR) / (2 * p)
            for r in range(32):
                w = _expected_row_width(cam, r, uL, uR)
                abs_err = max(abs_err, abs((rr[r] - rl[r]) - w))
                if cam["blur_px"] >= 0.7:
                    abs_err = max(abs_err, abs((rr[r] + rl[r]) / 2 - C))
        worst_abs = max(worst_abs, abs_err)
        # the same with 8-bit quantised noise-free frames and the crude estimator
        q = [to_dn(cam, im) for im in (static, moved)]
        cl, cr = crude_edges(np.stack([q[0]] * 2 + [q[1]] * 2))
        print(f"  blur {cam['blur_px']:.2f} px, contact col {cam['contact_column_px']:.2f}, row "
              f"{cam['contact_row_px']:.2f}: static edges {xl0:.4f} / {xr0:.4f} px (gap row 0 "
              f"{rr0[0] - rl0[0]:.2f} px); recovered shifts {dl:+.7f} / {dr:+.7f} px "
              f"(error {err:.1e}); per-row absolute error {abs_err:.1e} px "
              f"({'width and centre' if cam['blur_px'] >= 0.7 else 'width'}); "
              f"crude 8-bit: {cl[2] - cl[0]:+.4f} / {cr[2] - cr[0]:+.4f} px")
    ok &= worst_shift <= tol
    ok &= worst_abs <= 1e-3
    # exposure (motion blur) of a uniformly moving scene: centred exposure = mid position
    cam, _ = resolve_camera(dict(noise=False, exposure_s=4.5e-6, exposure_samples=4,
                                 contact_column_px=31.0, contact_row_px=64.0), seed=3)
    geo = Geometry(cam)
    p = cam["pixel_m"]
    offs = exposure_offsets(cam)
    v = 1.0  # m/s, both beads
    blurred = geo.mean_electrons((v * offs)[None, :], (v * offs)[None, :])[0]
    flat, dark = geo.mean_electrons([-1.0, 5e-3], [1.0, -5e-3])
    still = geo.mean_electrons([0.0], [0.0])[0]
    bl = exact_edges(blurred, flat, dark)
    st = exact_edges(still, flat, dark)
    mb = max(abs(bl[0] - st[0]), abs(bl[1] - st[1]))
    print(f"  motion blur: both beads at 1 m/s over a 4.5 us centred exposure, edges move "
          f"{mb:.1e} px from the still frame (expected ~0: symmetric exposure)")
    ok &= mb < 1e-3
    # noise: static and shifted frames with the default noisy camera, crude estimator
    cam, rng = resolve_camera(dict(contact_column_px=31.37, contact_row_px=64.2), seed=11)
    geo = Geometry(cam)
    p = cam["pixel_m"]
    nfr = 200
    el = geo.mean_electrons([0.0, shifts[0] * p], [0.0, shifts[1] * p])
    z = 1 + cam["flicker"] * rng.standard_normal(2 * nfr)
    frames = np.stack([to_dn(cam, el[i // nfr] * z[i], rng) for i in range(2 * nfr)])
    cl, cr = crude_edges(frames)
    sl = cl[nfr:].mean() - cl[:nfr].mean()
    sr = cr[nfr:].mean() - cr[:nfr].mean()
    sdl = np.std(cl[:nfr], ddof=1)
    sdr = np.std(cr[:nfr], ddof=1)
    print(f"  noisy 8-bit camera (defaults), {nfr} static + {nfr} shifted frames, crude estimator: "
          f"mean shifts {sl:+.4f} / {sr:+.4f} px; per-frame sd {sdl:.4f} / {sdr:.4f} px "
          f"= {sdl * p * 1e6:.2f} / {sdr * p * 1e6:.2f} um")
    ok &= abs(sl - shifts[0]) <= tol and abs(sr - shifts[1]) <= tol
    # PNG round trip, 8 and 16 bit, and a rendered recording read back
    rt = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as td:
        for bits in (8, 16):
            a = rt.integers(0, 2**bits, size=(64, 64))
            path = os.path.join(td, f"t{bits}.png")
            with open(path, "wb") as fh:
                fh.write(png_bytes(a, bits))
            good = np.array_equal(read_png(path), a)
            ok &= good
            print(f"  PNG {bits}-bit round trip: {'ok' if good else 'MISMATCH'}")
        rec = os.path.join(td, "rec")
        render_recording(rec, range(-3, 4), 0, 111111.0,
                         lambda t: (np.zeros_like(t), np.zeros_like(t)), seed=5)
        names = sorted(os.listdir(rec))
        idx, tt, st = load_recording(rec)
        print(f"  recording files: {names[:3]} ... {names[-3:]}; indices {idx.tolist()}, "
              f"times {tt[0]:.3e}..{tt[-1]:.3e} s; mean DN {st.mean():.1f}, max {st.max():.0f}")
        ok &= idx.tolist() == list(range(-3, 4))
    print(f"  worst shift error {worst_shift:.2e} px (tolerance {tol}), worst per-row absolute "
          f"error {worst_abs:.2e} px (tolerance 1e-3); {time.perf_counter() - t0:.1f} s")
    print("check passed" if ok else "check FAILED")
    return 0 if ok else 1


# ----------------------------------------------------------------------------- CLI

def read_traces(path):
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if header[0] != "time_s":
        raise SystemExit(f"{path}: first column must be time_s, got {header[0]!r}")
    return header, data


def displacement_from_samples(t, uL, uR, exposure):
    """Displacements at arbitrary times from frame samples: exact at the samples,
    cubic spline (not-a-knot) between them when an exposure needs sub-frame times."""
    if exposure == 0:
        return lambda tt: (np.interp(tt, t, uL), np.interp(tt, t, uR))
    from scipy.interpolate import CubicSpline
    sL = CubicSpline(t, uL)
    sR = CubicSpline(t, uR)
    return lambda tt: (sL(tt), sR(tt))


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--traces", help="CSV time_s,bead_<a>,... (chain_traces.py format)")
    p.add_argument("--interface", type=int, help="n: film beads n and n+1")
    p.add_argument("--out", help="output recording folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--fps", type=float, help="frame rate (default: from the time spacing)")
    p.add_argument("--seed", type=int, default=None, help="numpy default_rng seed")
    p.add_argument("--bits", type=int, choices=(8, 16), default=8)
    p.add_argument("--blur-px", type=float)
    p.add_argument("--read-noise-dn", type=float, help="DN of an 8-bit scale")
    p.add_argument("--flicker", type=float, help="rms multiplicative, per frame")
    p.add_argument("--contact-column", type=float, help="contact point column, px")
    p.add_argument("--contact-row", type=float, help="chain axis row, px")
    p.add_argument("--pixel-m", type=float, help="pixel size in the object plane, m")
    p.add_argument("--radius", type=float, help="bead radius, m")
    p.add_argument("--exposure", type=float, help="exposure window, s (0 = instantaneous)")
    p.add_argument("--exposure-samples", type=int)
    p.add_argument("--shadow-level", type=float)
    p.add_argument("--vignette", type=float)
    p.add_argument("--gradient", type=float)
    p.add_argument("--full-well", type=float, help="electrons at full scale")
    p.add_argument("--bright-fraction", type=float)
    p.add_argument("--black-level-dn", type=float)
    p.add_argument("--no-noise", action="store_true", help="noise-free frames (still quantised)")
    p.add_argument("--check", action="store_true", help="self-check, then exit")
    p.add_argument("--measure", metavar="DIR", help="print this file's edge estimates of a recording")
    return p


def camera_params_from_args(args):
    m = {
        "blur_px": args.blur_px, "read_noise_dn": args.read_noise_dn, "flicker": args.flicker,
        "contact_column_px": args.contact_column, "contact_row_px": args.contact_row,
        "pixel_m": args.pixel_m, "radius_m": args.radius, "exposure_s": args.exposure,
        "exposure_samples": args.exposure_samples, "shadow_level": args.shadow_level,
        "vignette": args.vignette, "gradient": args.gradient, "full_well_e": args.full_well,
        "bright_fraction": args.bright_fraction, "black_level_dn": args.black_level_dn,
        "bits": args.bits,
    }
    if args.no_noise:
        m["noise"] = False
    return {k: v for k, v in m.items() if v is not None}


def main(argv=None):
    args = build_parser().parse_args(argv)
    if args.check:
        return run_check()
    if args.measure:
        idx, tt, stack = load_recording(args.measure)
        xl, xr = crude_edges(stack)
        print("index,time_s,left_edge_px,right_edge_px")
        for i, t, a, b in zip(idx, tt, xl, xr):
            print(f"{int(i)},{float(t)!r},{a:.6f},{b:.6f}")
        return 0
    if not (args.traces and args.interface and args.out):
        raise SystemExit("need --traces, --interface and --out (or --check / --measure)")
    header, data = read_traces(args.traces)
    n = args.interface
    try:
        cL = header.index(f"bead_{n}")
        cR = header.index(f"bead_{n + 1}")
    except ValueError:
        raise SystemExit(f"{args.traces}: needs columns bead_{n} and bead_{n + 1}")
    t = data[:, 0]
    if t.size < 2 and args.fps is None:
        raise SystemExit("need two rows or --fps")
    if args.fps is not None:
        fps = args.fps
    else:
        fps = (t.size - 1) / (t[-1] - t[0])
        if abs(round(fps) - fps) < 1e-6 * fps:
            fps = float(round(fps))
    k = t * fps
    idx = np.rint(k).astype(np.int64)
    off = np.max(np.abs(k - idx))
    if off > 1e-3:
        raise SystemExit(f"times are not on the k/fps grid (off by up to {off:.3g} frames); "
                         f"frames must be at integer multiples of 1/fps from the trigger")
    params = camera_params_from_args(args)
    if args.seed is None:
        args.seed = int(np.random.default_rng().integers(0, 2**63 - 1))
    cam0, _ = resolve_camera(params, args.seed)
    disp = displacement_from_samples(t, data[:, cL], data[:, cR], cam0["exposure_s"])
    meta = {"traces": os.path.abspath(args.traces), "interface": n,
            "beads": [n, n + 1], "max_grid_offset_frames": float(off)}
    info = render_recording(args.out, idx, 0, fps, disp, params, args.seed, meta, args.overwrite)
    c = info["camera"]
    print(f"wrote {args.out}: {idx.size} frames {idx[0]}..{idx[-1]} at {fps!r} fps, contact column "
          f"{c['contact_column_px']:.3f} px, row {c['contact_row_px']:.3f} px, "
          f"{info['render_seconds']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
