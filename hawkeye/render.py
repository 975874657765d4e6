"""Drawing for the simulator: lenses, the static court background, players and the shuttle.

Every picture is made by the camera model itself, so the videos agree with the true cameras
to sub-pixel: the background casts each sub-pixel's ray (``Lens.rays``) into the hall, the
moving objects are projected with ``Lens.project``. Pixel convention of the contract: the
centre of the top-left pixel is (0, 0). Images are BGR uint8 (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from hawkeye import court
from hawkeye.camera import CameraModel
from hawkeye.flight import SHUTTLE

LENSES: tuple[str, ...] = ("tsai", "brown")

# --- lenses -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Lens:
    """A camera as the renderer uses it: ``project`` and ``rays`` consistent with each other.

    ``tsai`` delegates to :class:`CameraModel` (its kappa1/kappa2). ``brown`` uses the pinhole
    part of the camera (f, cx, cy, sx, R, T) with a Brown-Conrady distortion of the normalised
    ideal coordinates (x, y) = (X/Z, Y/Z) (Brown 1966; OpenCV's k1, k2, p1, p2):
    x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2), likewise y; r^2 = x^2 + y^2.
    """

    camera: CameraModel
    model: str = "tsai"
    brown: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @property
    def image_size(self) -> tuple[int, int]:
        return self.camera.image_size

    @property
    def centre_m(self) -> np.ndarray:
        return self.camera.centre_m

    def depth_m(self, xyz_m: np.ndarray) -> np.ndarray:
        return self.camera.depth_m(xyz_m)

    def _brown_distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2 = self.brown
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def project(self, xyz_m: np.ndarray) -> np.ndarray:
        """(N, 3) court frame, metres -> (N, 2) raw pixels; NaN behind the camera."""
        if self.model == "tsai":
            return self.camera.project(xyz_m)
        c = self.camera
        pc = c.to_camera(xyz_m)
        z = np.where(pc[:, 2] > 0, pc[:, 2], np.nan)
        xd, yd = self._brown_distort(pc[:, 0] / z, pc[:, 1] / z)
        return np.column_stack([c.sx * c.f_px * xd + c.cx, c.f_px * yd + c.cy])

    def normalised_from_pixels(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 2) ideal normalised coordinates (Brown inverted by
        fixed-point iteration, converged to < 1e-12 for the few-% distortions used here)."""
        c = self.camera
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        xd = (uv[:, 0] - c.cx) / (c.sx * c.f_px)
        yd = (uv[:, 1] - c.cy) / c.f_px
        x, y = xd.copy(), yd.copy()
        for _ in range(60):
            fx, fy = self._brown_distort(x, y)
            ex, ey = xd - fx, yd - fy
            x, y = x + ex, y + ey
            if max(np.abs(ex).max(initial=0.0), np.abs(ey).max(initial=0.0)) < 1e-11:
                break
        return np.column_stack([x, y])

    def rays(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 3) unit viewing directions in the court frame.

        For ``tsai`` the formula of CameraModel.rays, written out elementwise: a large
        (N, 3) @ (3, 3) product goes through threaded BLAS, which is slow on a busy machine.
        """
        c = self.camera
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        if self.model == "tsai":
            xd = (uv[:, 0] - c.cx) / c.sx
            yd = uv[:, 1] - c.cy
            k = c.distort_factor(xd * xd + yd * yd)
            x, y, z = xd * k, yd * k, c.f_px
        else:
            xy = self.normalised_from_pixels(uv)
            x, y, z = xy[:, 0], xy[:, 1], 1.0
        R = c.R
        d = np.empty((len(uv), 3))
        for j in range(3):
            d[:, j] = x * R[0, j] + y * R[1, j] + z * R[2, j]
        d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        return d


def brown_for_camera(camera: CameraModel, rng: np.random.Generator) -> tuple[float, ...]:
    """Plausible Brown-Conrady (k1, k2, p1, p2): barrel of 2-4 % at the image corner, a small
    k2 and decentring terms of a few 1e-4 (a real lens is not exactly Tsai's)."""
    w, h = camera.image_size
    r_corner2 = ((w / 2) ** 2 + (h / 2) ** 2) / camera.f_px**2
    k1 = -rng.uniform(0.02, 0.04) / r_corner2
    k2 = rng.uniform(-0.3, 0.3) * abs(k1) / r_corner2
    p1, p2 = rng.uniform(-4e-4, 4e-4, 2)
    return float(k1), float(k2), float(p1), float(p2)


def best_tsai_fit(lens: Lens, grid: int = 40) -> tuple[CameraModel, float]:
    """The Tsai camera (kappa1, kappa2; pinhole part unchanged) closest to a Brown lens.

    Linear least squares of x_u = x_d (1 + k1 r_d^2 + k2 r_d^4) over a grid of raw pixels,
    x_u from the exact Brown inverse. Returns the camera and the RMS error (px) of its
    projection against the Brown projection over the grid.
    """
    c = lens.camera
    w, h = c.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, grid), np.linspace(0, h - 1, grid))
    uv = np.column_stack([u.ravel(), v.ravel()])
    ideal = lens.normalised_from_pixels(uv) * c.f_px  # ideal px rel. principal point
    xd = (uv[:, 0] - c.cx) / c.sx
    yd = uv[:, 1] - c.cy
    r2 = xd * xd + yd * yd
    A = np.concatenate(
        [np.column_stack([xd * r2, xd * r2 * r2]), np.column_stack([yd * r2, yd * r2 * r2])]
    )
    b = np.concatenate([ideal[:, 0] - xd, ideal[:, 1] - yd])
    scale = np.array([1.0 / r2.max(), 1.0 / r2.max() ** 2])  # conditioning
    k = np.linalg.lstsq(A / scale, b, rcond=None)[0] / scale
    fit = CameraModel(c.image_size, c.f_px, c.cx, c.cy, c.R, c.T, c.sx, float(k[0]), float(k[1]))
    rays = lens.rays(uv)
    pts = lens.centre_m + 10.0 * rays
    rms = float(np.sqrt(np.mean(np.sum((fit.project(pts) - uv) ** 2, axis=1))))
    return fit, rms


# --- background ---------------------------------------------------------------------------

HALL_X_M = 8.5  # side walls at |x| = HALL_X_M
HALL_FAR_Y_M = 11.5  # the walls behind the ends, at |y| = HALL_FAR_Y_M
HALL_CEILING_M = 9.0
COURT_MAT_MARGIN_M = (0.9, 1.6)  # the court-coloured floor beyond the outer lines (x, y)
POST_RADIUS_M = 0.02
TAPE_VISIBLE_M = court.NET_TAPE_WIDTH_M / 2  # the tape is doubled over the cord
NET_MESH_ALPHA = 0.3  # cover fraction of the mesh (cords about 2 mm every 18 mm, both ways)
LIGHT_DIR = np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0])


@dataclass(frozen=True)
class SceneStyle:
    """Colours (BGR, 0-255) and textures of one hall, chosen per seed."""

    court_bgr: tuple[float, float, float]
    surround_bgr: tuple[float, float, float]
    line_bgr: tuple[float, float, float]
    wall_bgr: tuple[float, float, float]
    board_bgr: np.ndarray  # (K, 3) advertising boards along the walls
    post_bgr: tuple[float, float, float]
    texture: np.ndarray  # (G, G) value noise on the floor, mean 0
    plank_gain: np.ndarray  # (P,) brightness of wooden planks
    white_balance: np.ndarray = field(default_factory=lambda: np.ones(3))
    vignetting: float = 0.1


def make_style(rng: np.random.Generator) -> SceneStyle:
    """A random but plausible hall: green or blue court, white or yellow lines."""
    court_bgr = [(62, 118, 38), (150, 92, 35), (60, 100, 45), (135, 85, 50)][rng.integers(4)]
    surround = [(70, 120, 170), (105, 105, 100), (45, 75, 40), (90, 80, 130)][rng.integers(4)]
    line = (232, 235, 235) if rng.random() < 0.75 else (45, 205, 225)
    texture = ndimage.gaussian_filter(rng.normal(0, 1, (160, 160)), 1.0)
    texture /= texture.std()
    return SceneStyle(
        court_bgr=tuple(float(c) for c in court_bgr),
        surround_bgr=tuple(float(c) for c in surround),
        line_bgr=line,
        wall_bgr=tuple(float(c) for c in rng.uniform(90, 150, 3)),
        board_bgr=rng.uniform(30, 230, (24, 3)),
        post_bgr=tuple(float(c) for c in rng.uniform(30, 70, 3)),
        texture=texture,
        plank_gain=rng.uniform(0.85, 1.1, 400),
    )


def _texture_at(style: SceneStyle, a: np.ndarray, b: np.ndarray, cell_m: float) -> np.ndarray:
    g = style.texture.shape[0]
    return ndimage.map_coordinates(
        style.texture, [a / cell_m + g / 2, b / cell_m + g / 2], order=1, mode="wrap"
    )


def _floor_colour(style: SceneStyle, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    mx = court.HALF_WIDTH_DOUBLES_M + COURT_MAT_MARGIN_M[0]
    my = court.HALF_LENGTH_M + COURT_MAT_MARGIN_M[1]
    on_mat = (np.abs(x) <= mx) & (np.abs(y) <= my)
    planks = style.plank_gain[(np.floor(x / 0.14).astype(int)) % len(style.plank_gain)]
    surround = np.asarray(style.surround_bgr) * planks[:, None]
    col = np.where(on_mat[:, None], np.asarray(style.court_bgr), surround)
    grain = 1.0 + 0.025 * _texture_at(style, x, y, 0.2) + 0.01 * _texture_at(style, y, x, 0.03)
    return col * grain[:, None]  # the painted lines are added by _line_cover


def _wall_colour(style: SceneStyle, along: np.ndarray, z: np.ndarray) -> np.ndarray:
    col = np.tile(np.asarray(style.wall_bgr), (len(z), 1))
    col *= (1.0 + 0.04 * _texture_at(style, along, z, 0.5))[:, None]
    boards = z < 1.0
    k = (np.floor(along / 2.0).astype(int)) % len(style.board_bgr)
    col[boards] = style.board_bgr[k[boards]]
    col[z > HALL_CEILING_M - 1e-6] = 40.0
    return col


def _behind_colour(style: SceneStyle, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, ...]:
    """Colour (N, 3) and distance (N,) of what each ray meets beyond the net: floor or walls."""
    n = len(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[:, 2] < 0, -c[2] / d[:, 2], np.inf)
        # the end wall each ray runs toward (a camera beyond the far end sees the near one)
        t_far = np.where(d[:, 1] != 0, (np.sign(d[:, 1]) * HALL_FAR_Y_M - c[1]) / d[:, 1],
                         np.inf)
        t_far = np.where(t_far > 0, t_far, np.inf)
        t_side = np.where(d[:, 0] != 0, (np.sign(d[:, 0]) * HALL_X_M - c[0]) / d[:, 0], np.inf)
        t_ceil = np.where(d[:, 2] > 0, (HALL_CEILING_M - c[2]) / d[:, 2], np.inf)
    t_wall = np.minimum(np.minimum(t_far, t_side), t_ceil)
    t = np.minimum(t_floor, t_wall)
    p = c + t[:, None] * d
    col = np.empty((n, 3))
    floor = t_floor <= t_wall
    col[floor] = _floor_colour(style, p[floor, 0], p[floor, 1])
    wall = ~floor
    along = np.where(t_far[wall] <= t_side[wall], p[wall, 0], p[wall, 1])
    col[wall] = _wall_colour(style, along, np.minimum(p[wall, 2], HALL_CEILING_M))
    return col, t


def _net_layer(style: SceneStyle, c: np.ndarray, d: np.ndarray, t_behind: np.ndarray):
    """Alpha (N,) and colour (N, 3) of the net, its tape and the posts in front of t_behind."""
    n = len(d)
    alpha = np.zeros(n)
    col = np.zeros((n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_net = np.where(d[:, 1] != 0, -c[1] / d[:, 1], np.inf)  # from either end
        t_net = np.where(t_net > 0, t_net, np.inf)
    p = c + np.where(np.isfinite(t_net), t_net, 0.0)[:, None] * d
    top = court.net_top_height_m(p[:, 0])
    in_net = (np.abs(p[:, 0]) <= court.NET_POST_X_M) & (t_net < t_behind)
    tape = in_net & (p[:, 2] <= top) & (p[:, 2] >= top - TAPE_VISIBLE_M)
    mesh = in_net & (p[:, 2] < top - TAPE_VISIBLE_M) & (p[:, 2] >= top - court.NET_DEPTH_M)
    alpha[mesh] = NET_MESH_ALPHA
    col[mesh] = (22.0, 26.0, 22.0)
    alpha[tape] = 1.0
    col[tape] = 238.0
    for px in (-court.NET_POST_X_M, court.NET_POST_X_M):
        # only rays passing within a few cm of the post's axis can meet it
        near = np.flatnonzero(np.abs(p[:, 0] - px) < 0.5)
        if near.size == 0:
            continue
        t_post, normal = _ray_post(c, d[near], px)
        front = np.where(tape[near] | mesh[near], t_net[near], np.inf)
        hit = t_post < np.minimum(t_behind[near], front)
        shade = 0.45 + 0.55 * np.clip(normal[hit] @ LIGHT_DIR, 0.0, 1.0)
        alpha[near[hit]] = 1.0
        col[near[hit]] = np.asarray(style.post_bgr) * shade[:, None]
    return alpha, col


def _ray_post(c: np.ndarray, d: np.ndarray, post_x: float) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each ray to a net post (vertical cylinder with a flat top), and normals."""
    r, height = POST_RADIUS_M, court.NET_HEIGHT_POSTS_M
    ox, oy = c[0] - post_x, c[1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    disc = b * b - 4 * a * (ox * ox + oy * oy - r * r)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        z_side = c[2] + t_side * d[:, 2]
        t_side = np.where((disc > 0) & (z_side >= 0) & (z_side <= height), t_side, np.inf)
        t_top = np.where(d[:, 2] < 0, (height - c[2]) / d[:, 2], np.inf)
    ptop = c + np.where(np.isfinite(t_top), t_top, 0.0)[:, None] * d
    on_top = (ptop[:, 0] - post_x) ** 2 + ptop[:, 1] ** 2 <= r * r
    t_top = np.where(on_top, t_top, np.inf)
    t = np.minimum(t_side, t_top)
    ps = c + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    normal = np.column_stack([(ps[:, 0] - post_x) / r, ps[:, 1] / r, np.zeros(len(d))])
    normal[t_top <= t_side] = (0.0, 0.0, 1.0)
    return t, normal


@dataclass(frozen=True)
class Background:
    """The static picture of one camera.

    image : (h, w, 3) uint8, everything composited. behind : (h, w, 3) uint8, the same
    without net, tape and posts. net_alpha : (h, w) float32 cover of net/tape/posts.
    net_premult : (h, w, 3) float32 their colour times alpha. Objects behind the net are
    drawn on ``behind`` and re-covered with ``behind*(1-alpha) + net_premult``.
    """

    image: np.ndarray
    behind: np.ndarray
    net_alpha: np.ndarray
    net_premult: np.ndarray


def _render_pixels(lens: Lens, style: SceneStyle, uv_px: np.ndarray, s: int):
    """Box-filtered layers of the pixels centred at uv_px (P, 2): s x s rays each.

    Returns behind (P, 3), alpha (P,), premultiplied net colour (P, 3), all float32.
    """
    off = (np.arange(s) + 0.5) / s - 0.5
    ou, ov = np.meshgrid(off, off)
    sub = np.column_stack([ou.ravel(), ov.ravel()])  # (s*s, 2)
    uv = (uv_px[:, None, :] + sub[None, :, :]).reshape(-1, 2)
    d = lens.rays(uv)
    col_b, t_b = _behind_colour(style, lens.centre_m, d)
    a, col_n = _net_layer(style, lens.centre_m, d, t_b)
    n = s * s
    behind = col_b.reshape(-1, n, 3).mean(axis=1)
    alpha = a.reshape(-1, n).mean(axis=1)
    premult = (col_n * a[:, None]).reshape(-1, n, 3).mean(axis=1)
    return behind.astype(np.float32), alpha.astype(np.float32), premult.astype(np.float32)


def _near_line_pixels(lens: Lens, reach_px: float = 2.0) -> np.ndarray:
    """(h, w) bool: pixels whose floor footprint comes within reach_px of a painted line."""
    w, h = lens.image_size
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d = lens.rays(np.column_stack([uu.ravel(), vv.ravel()]))
    c = lens.centre_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < -1e-9, -c[2] / d[:, 2], np.nan)
    x = (c[0] + t * d[:, 0]).reshape(h, w)
    y = (c[1] + t * d[:, 1]).reshape(h, w)
    # footprint: how far the floor point moves between neighbouring pixel centres
    fx = np.maximum(np.abs(np.gradient(x, axis=0)), np.abs(np.gradient(x, axis=1)))
    fy = np.maximum(np.abs(np.gradient(y, axis=0)), np.abs(np.gradient(y, axis=1)))
    near = np.zeros((h, w), bool)
    with np.errstate(invalid="ignore"):
        for st in court.LINE_STRIPS:
            dx = np.maximum(np.maximum(st.x_min - x, x - st.x_max), 0.0)
            dy = np.maximum(np.maximum(st.y_min - y, y - st.y_max), 0.0)
            near |= (dx <= reach_px * fx) & (dy <= reach_px * fy)
    return near


def _line_cover(lens: Lens, uv_px: np.ndarray, n: int) -> np.ndarray:
    """(P,) cover of the painted lines at pixels uv_px (P, 2), filtered by a tent kernel.

    The pixel response is the tent (1-|du|)(1-|dv|) over [-1, 1]^2 px -- the pixel's box
    convolved with a one-pixel optical blur. Its integer samples reproduce linear functions
    exactly, so the intensity centroid across a line equals the line's true centre even for
    lines thinner than a pixel (a box response would lock it to pixel rows). Integrated on
    n x n stratified rays.
    """
    off = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    ou, ov = np.meshgrid(off, off)
    sub = np.column_stack([ou.ravel(), ov.ravel()])
    weight = (1.0 - np.abs(sub[:, 0])) * (1.0 - np.abs(sub[:, 1]))
    weight /= weight.sum()
    d = lens.rays((uv_px[:, None, :] + sub[None, :, :]).reshape(-1, 2))
    c = lens.centre_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < 0, -c[2] / d[:, 2], np.inf)
        on = court.is_on_line(c[0] + t * d[:, 0], c[1] + t * d[:, 1]) & np.isfinite(t)
    return on.reshape(-1, n * n).astype(np.float32) @ weight.astype(np.float32)


def render_background(
    lens: Lens, style: SceneStyle, supersample: int = 3, line_samples: int = 10
) -> Background:
    """Ray-cast the hall once.

    Floor, walls, net and posts: box filtered over s x s sub-pixel rays per pixel, sub-pixel
    (a, b) of pixel (i, j) looking along the ray of raw pixel
    (j - 0.5 + (b + 0.5)/s, i - 0.5 + (a + 0.5)/s), s = ``supersample``. Painted lines:
    their tent-filtered cover (:func:`_line_cover`, ``line_samples``^2 rays) on the pixels
    near them, so each line's centre is where the lens model puts it to a small fraction
    of a pixel. The net and posts cover the floor and lines.
    """
    w, h = lens.image_size
    behind = np.empty((h * w, 3), np.float32)
    alpha = np.empty(h * w, np.float32)
    premult = np.empty((h * w, 3), np.float32)
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    s = int(supersample)
    step = max(1, 250_000 // (s * s))
    for k in range(0, h * w, step):
        sel = slice(k, min(k + step, h * w))
        behind[sel], alpha[sel], premult[sel] = _render_pixels(lens, style, uv[sel], s)
    fine = np.flatnonzero(_near_line_pixels(lens).ravel())
    step = max(1, 250_000 // line_samples**2)
    line_bgr = np.asarray(style.line_bgr, np.float32)
    for k in range(0, len(fine), step):
        sel = fine[k : k + step]
        cover = _line_cover(lens, uv[sel], line_samples)[:, None]
        behind[sel] = behind[sel] * (1.0 - cover) + line_bgr * cover
    behind, alpha, premult = behind.reshape(h, w, 3), alpha.reshape(h, w), premult.reshape(h, w, 3)
    # vignetting and white balance of this camera, applied to every layer alike
    r2 = ((uu - lens.camera.cx) ** 2 + (vv - lens.camera.cy) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    gain = ((1.0 - style.vignetting * r2)[..., None] * style.white_balance).astype(np.float32)
    behind *= gain
    premult *= gain
    image = behind * (1.0 - alpha[..., None]) + premult
    # exact per sub-sample compositing differs from this only where alpha varies inside a pixel
    to_u8 = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    return Background(to_u8(image), to_u8(behind), alpha, premult)


# --- moving objects -----------------------------------------------------------------------


def shuttle_outline_m(
    cork_m: np.ndarray, axis: np.ndarray, eye_m: np.ndarray, n: int = 14
) -> tuple[np.ndarray, np.ndarray]:
    """3D outline points of a shuttle: the cork's silhouette ring and the skirt's two rings.

    cork_m : (K, 3) cork centres; axis : (K, 3) unit vectors from the cork to the skirt
    (backwards along the flight); eye_m : (3,) camera centre. Returns cork points (K, n, 3)
    (a ring of the cork radius perpendicular to the line of sight, the sphere's outline)
    and skirt points (K, 2n, 3) (rings where the feathers leave the cork and at the rim);
    the skirt is a convex truncated cone, so its picture is the hull of their images.
    """
    g = SHUTTLE
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    cs, sn = np.cos(ang), np.sin(ang)

    def ring(centre, normal, radius):
        ref = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = _cross(normal, ref)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = _cross(normal, e1)
        return centre[:, None, :] + radius * (
            cs[None, :, None] * e1[:, None, :] + sn[None, :, None] * e2[:, None, :]
        )

    sight = cork_m - eye_m
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    cork = ring(cork_m, sight, g.cork_radius_m)
    base = ring(cork_m + g.skirt_base_m * axis, axis, g.skirt_base_diameter_m / 2)
    rim = ring(cork_m + g.skirt_length_m * axis, axis, g.skirt_diameter_m / 2)
    return cork, np.concatenate([base, rim], axis=1)


SHUTTLE_SUPERSAMPLE = 4
CORK_BGR = np.array([236.0, 240.0, 242.0])
SKIRT_BGR = np.array([214.0, 226.0, 232.0])
SKIRT_ALPHA = SHUTTLE.feather_opacity  # feathers let a little of the background through


def shuttle_coverage(
    cork_uv: np.ndarray, skirt_uv: np.ndarray
) -> tuple[tuple[int, int], np.ndarray, np.ndarray] | None:
    """Anti-aliased, motion-blurred cover of the cork and the skirt in a small patch.

    cork_uv : (K, n, 2), skirt_uv : (K, m, 2) raw pixels of the outlines at K sub-exposure
    instants. Each instant is filled at SHUTTLE_SUPERSAMPLE^2 samples per pixel (cork in front
    of the skirt), the K instants are averaged (the exposure). Returns the patch origin
    (x0, y0) in pixels and the covers (ph, pw) in [0, 1] of cork and skirt; None if empty.
    """
    allp = np.concatenate([cork_uv.reshape(-1, 2), skirt_uv.reshape(-1, 2)])
    if not np.isfinite(allp).all():
        return None
    x0, y0 = np.floor(allp.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(allp.max(axis=0)).astype(int) + 2
    pw, ph = x1 - x0, y1 - y0
    if pw > 400 or ph > 400:
        return None
    s = SHUTTLE_SUPERSAMPLE
    shift = 4
    acc_cork = np.zeros((ph * s, pw * s), np.float32)
    acc_skirt = np.zeros((ph * s, pw * s), np.float32)
    label = np.zeros((ph * s, pw * s), np.uint8)
    origin = np.array([x0, y0], float)
    for k in range(len(cork_uv)):
        label[:] = 0
        for pts, value in ((skirt_uv[k], 1), (cork_uv[k], 2)):
            sub = ((pts - origin + 0.5) * s - 0.5) * (1 << shift)
            hull = cv2.convexHull(np.rint(sub).astype(np.int32))
            cv2.fillConvexPoly(label, hull, value, lineType=cv2.LINE_8, shift=shift)
        acc_skirt += label == 1
        acc_cork += label == 2
    k = float(len(cork_uv))
    cork = cv2.resize(acc_cork, (pw, ph), interpolation=cv2.INTER_AREA) / k
    skirt = cv2.resize(acc_skirt, (pw, ph), interpolation=cv2.INTER_AREA) / k
    return (int(x0), int(y0)), cork, skirt


def composite_shuttle(img: np.ndarray, origin_xy: tuple[int, int], cover, gain: float) -> None:
    """Blend a shuttle cover (from :func:`shuttle_coverage`) into ``img`` in place.

    origin_xy : where pixel (0, 0) of ``img`` lies in the full image (for sub-images).
    """
    (x0, y0), cork, skirt = cover
    x0 -= origin_xy[0]
    y0 -= origin_xy[1]
    h, w = img.shape[:2]
    ph, pw = cork.shape
    ax0, ay0, ax1, ay1 = max(x0, 0), max(y0, 0), min(x0 + pw, w), min(y0 + ph, h)
    if ax0 >= ax1 or ay0 >= ay1:
        return
    c = cork[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0, None]
    sk = SKIRT_ALPHA * skirt[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0, None]
    region = img[ay0:ay1, ax0:ax1].astype(np.float32)
    out = region * (1.0 - c - sk) + gain * (CORK_BGR * c + SKIRT_BGR * sk)
    img[ay0:ay1, ax0:ax1] = np.clip(out + 0.5, 0, 255).astype(np.uint8)


# --- players ------------------------------------------------------------------------------


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (np.cross is slow for small arrays)."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


@dataclass(frozen=True)
class PlayerLook:
    """How a player looks: height (m) and clothing colours (BGR)."""

    height_m: float
    shirt_bgr: tuple[float, float, float]
    shorts_bgr: tuple[float, float, float]
    skin_bgr: tuple[float, float, float]


def make_player_look(rng: np.random.Generator) -> PlayerLook:
    skin = [(150, 175, 215), (95, 125, 170), (60, 85, 120), (130, 160, 200)][rng.integers(4)]
    return PlayerLook(
        height_m=float(rng.uniform(1.65, 1.9)),
        shirt_bgr=tuple(float(c) for c in rng.uniform(20, 235, 3)),
        shorts_bgr=tuple(float(c) for c in rng.uniform(15, 120, 3)),
        skin_bgr=tuple(float(c) for c in skin),
    )


def _boxes(a: np.ndarray, b: np.ndarray, size: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """(B, 8, 3) corners of boxes around segments a (B, 3) -> b (B, 3).

    size : (B, 2) width (across ``facing``) and depth (m). Corner k = 4 e + 2 i + j: end e
    (a or b), side i, front/back j.
    """
    u = b - a
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    side = _cross(u, facing)
    bad = np.linalg.norm(side, axis=1) < 1e-6
    side[bad] = _cross(u[bad], [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    fwd = _cross(side, u)
    sw = side * size[:, :1] / 2
    fd = fwd * size[:, 1:] / 2
    corners = np.empty((len(a), 8, 3))
    for e, end in enumerate((a, b)):
        for i, si in enumerate((-1.0, 1.0)):
            for j, sj in enumerate((-1.0, 1.0)):
                corners[:, 4 * e + 2 * i + j] = end + si * sw + sj * fd
    return corners


_BOX_FACES = np.array(
    [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
)


@dataclass(frozen=True)
class PlayerFrames:
    """One player over T frames, projected and ready to draw (court frame metres -> px).

    box_uv : (T, B, 8, 2) raw pixels of the box corners (corner order of :func:`_boxes`);
    face_visible, face_shade : (T, B, 6) which faces turn towards the camera and their
    shading; box_order : (T, B) boxes far to near; head_uv, rim_uv : (T, 2) head centre and
    a point of its outline; shaft_uv : (T, 2, 2); racket_uv : (T, 16, 2) racket-head rim;
    box_bgr : (B, 3); head_bgr : (3,); depth_m : (T,) distance of the body from the camera;
    ok : (T,) every point in front of the camera.
    """

    box_uv: np.ndarray
    face_visible: np.ndarray
    face_shade: np.ndarray
    box_order: np.ndarray
    head_uv: np.ndarray
    rim_uv: np.ndarray
    shaft_uv: np.ndarray
    racket_uv: np.ndarray
    box_bgr: np.ndarray
    head_bgr: np.ndarray
    depth_m: np.ndarray
    ok: np.ndarray

    def bboxes(self, pad_px: int = 3) -> np.ndarray:
        """(T, 4) int boxes (x0, y0, x1, y1) px around everything drawn in each frame."""
        n = len(self.head_uv)
        uv = np.concatenate([self.box_uv.reshape(n, -1, 2), self.shaft_uv, self.racket_uv],
                            axis=1)
        r = np.linalg.norm(self.rim_uv - self.head_uv, axis=1)[:, None]
        lo = np.minimum(uv.min(axis=1), self.head_uv - r)
        hi = np.maximum(uv.max(axis=1), self.head_uv + r)
        box = np.column_stack([np.floor(lo) - pad_px, np.ceil(hi) + pad_px])
        return np.nan_to_num(box).astype(int)  # frames with points behind the eye: not ok


_RING = np.linspace(0, 2 * np.pi, 16, endpoint=False)
_UP = np.array([0.0, 0.0, 1.0])
_BOX_SIZE_M = np.array([[0.13, 0.14], [0.13, 0.14], [0.36, 0.22], [0.38, 0.22], [0.08, 0.08],
                        [0.08, 0.08]])  # legs, hips, torso, arms: width, depth


def player_frames(
    lens: Lens,
    feet_xy: np.ndarray,
    facing: np.ndarray,
    hand_m: np.ndarray,
    racket_head_m: np.ndarray,
    stride: np.ndarray,
    look: PlayerLook,
) -> PlayerFrames:
    """A player at T instants, built from boxes, a head and a racket, and projected.

    feet_xy : (T, 2) m; facing : (3,) horizontal unit vector; hand_m, racket_head_m :
    (T, 3) racket hand and racket-head centre, m; stride : (T,) leg swing when moving, m.
    All T instants are built and projected together (one lens call, no per-frame Python).
    """
    n = len(feet_xy)
    h = look.height_m
    base = np.column_stack([feet_xy, np.zeros(n)])
    right = _cross(facing, _UP)
    hip, shoulder = base + 0.52 * h * _UP, base + 0.82 * h * _UP
    r_sh, l_sh = shoulder + 0.21 * right - 0.04 * _UP, shoulder - 0.21 * right - 0.04 * _UP
    hang = 0.3 * facing - _UP
    l_hand = l_sh + 0.42 * h * hang / np.linalg.norm(hang)
    swing = stride[:, None] * facing
    a = np.stack([hip - 0.1 * right, hip + 0.1 * right, hip - 0.02 * _UP, hip + 0.1 * _UP,
                  r_sh, l_sh], axis=1)
    b = np.stack([base - 0.11 * right - swing, base + 0.11 * right + swing, hip + 0.13 * _UP,
                  shoulder, hand_m, l_hand], axis=1)
    nb = a.shape[1]
    boxes = _boxes(a.reshape(-1, 3), b.reshape(-1, 3), np.tile(_BOX_SIZE_M, (n, 1)),
                   facing).reshape(n, nb, 8, 3)
    axis = racket_head_m - hand_m
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    across = np.where(np.abs(axis @ right)[:, None] < 0.9, right, facing)
    e2 = _cross(_cross(axis, across), axis)
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    ring = (racket_head_m[:, None] + 0.14 * np.cos(_RING)[None, :, None] * axis[:, None]
            + 0.11 * np.sin(_RING)[None, :, None] * e2[:, None])
    head = shoulder + (0.13 * h - 0.11) * _UP
    shaft = np.stack([hand_m, racket_head_m - 0.14 * axis], axis=1)
    pts = np.concatenate([boxes.reshape(n, -1, 3), head[:, None], (head + 0.11 * _UP)[:, None],
                          shaft, ring], axis=1)  # (T, 8B + 20, 3)
    uv = lens.project(pts.reshape(-1, 3)).reshape(n, -1, 2)
    visible, shade, order = _box_faces(boxes, lens.centre_m)
    k = nb * 8
    feet = np.column_stack([feet_xy, np.ones(n)])
    return PlayerFrames(
        box_uv=uv[:, :k].reshape(n, nb, 8, 2),
        face_visible=visible,
        face_shade=shade,
        box_order=order,
        head_uv=uv[:, k],
        rim_uv=uv[:, k + 1],
        shaft_uv=uv[:, k + 2 : k + 4],
        racket_uv=uv[:, k + 4 :],
        box_bgr=np.array([look.skin_bgr, look.skin_bgr, look.shorts_bgr, look.shirt_bgr,
                          look.shirt_bgr, look.skin_bgr]),
        head_bgr=np.asarray(look.skin_bgr, float),
        depth_m=np.linalg.norm(feet - lens.centre_m, axis=1),
        ok=np.isfinite(uv).all(axis=(1, 2)),
    )


def _box_faces(boxes: np.ndarray, eye_m: np.ndarray):
    """Faces of boxes (T, B, 8, 3) turned towards eye_m (3,), their Lambert shading and the
    boxes' drawing order (far first, painter's algorithm): (T, B, 6), (T, B, 6), (T, B)."""
    faces3 = boxes[:, :, _BOX_FACES]  # (T, B, 6, 4, 3)
    normal = _cross(faces3[..., 1, :] - faces3[..., 0, :], faces3[..., 3, :] - faces3[..., 0, :])
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12
    centre = faces3.mean(axis=-2)
    middle = boxes.mean(axis=2)  # (T, B, 3)
    inward = np.sum(normal * (centre - middle[:, :, None]), axis=-1) < 0
    normal[inward] *= -1
    visible = np.sum(normal * (eye_m - centre), axis=-1) > 0
    shade = 0.5 + 0.5 * np.clip(normal @ LIGHT_DIR, 0.0, None)
    order = np.argsort(-np.linalg.norm(middle - eye_m, axis=-1), axis=1)
    return visible, shade, order


def draw_player(
    img: np.ndarray, origin_xy: tuple[int, int], frames: PlayerFrames, k: int, gain: float
) -> None:
    """Draw frame k of a player: shaded box faces facing the camera, far boxes first, then
    the head and the racket; anti-aliased at 1/16 px (OpenCV's shift 4)."""
    q = 16.0
    o = np.asarray(origin_xy, float)
    box_uv = np.rint((frames.box_uv[k] - o) * q).astype(np.int32)
    visible, shade = frames.face_visible[k], frames.face_shade[k]
    for i in frames.box_order[k]:
        col = frames.box_bgr[i] * gain
        for f in np.flatnonzero(visible[i]):
            poly = box_uv[i, _BOX_FACES[f]]
            cv2.fillConvexPoly(img, poly, (col * shade[i, f]).tolist(), cv2.LINE_AA, 4)
    centre_px, rim_px = (frames.head_uv[k] - o) * q, (frames.rim_uv[k] - o) * q
    r = int(round(float(np.linalg.norm(rim_px - centre_px))))
    cv2.circle(img, tuple(np.rint(centre_px).astype(int).tolist()), max(r, 1),
               (frames.head_bgr * 0.9 * gain).tolist(), -1, cv2.LINE_AA, 4)
    s0, s1 = np.rint((frames.shaft_uv[k] - o) * q).astype(int)
    dark = (30.0 * gain, 30.0 * gain, 32.0 * gain)
    cv2.line(img, tuple(s0.tolist()), tuple(s1.tolist()), dark, 1, cv2.LINE_AA, 4)
    ring = np.rint((frames.racket_uv[k] - o) * q).astype(np.int32)
    cv2.polylines(img, [ring], True, dark, 1, cv2.LINE_AA, 4)
