"""The learned modulator N_M(u, L) of the end-to-end mode (section VI-B): an MLP from what one
robot knows locally to the velocity it applies, trained to imitate ORCA (stages/learn/modulator.py).

Inputs of robot i, all in its own frame (rotated by -heading_i, the frame its scan is taken in):
the preferred velocity u_i and its own velocity v_i (both / max speed), its LiDAR scan L_i
(/ range) and the scan's change since the previous step (/ max speed). LiDAR shows no
velocities, and ORCA uses the neighbours' velocities: the change between two consecutive
scans is how N_M can tell a robot coming closer from a wall. The output, the applied velocity
in the same frame, is clipped to the max speed. With ``nm.shield`` (an addition to the paper's
N_M) the part of it that would close a beam's free gap by more than half in one step is then
projected out (``LearnedModulator.shielded``). Nothing else enters, so a robot's output does not change when a robot its beams do not
reach moves (decentralized).

Shapes: features (B, N, 4 + 2K) -> velocity (B, N, 2).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from stages.errors import GnnnavError
from stages.geometry.points import clip_norm
from stages.sim.lidar import Lidar
from stages.sim.modulators.base import Modulator, Snapshot


class NMNet(nn.Module):
    """N_M: an MLP of ``layers`` hidden layers of width ``hidden`` on 4 + 2K inputs, 2 outputs."""

    def __init__(self, beams: int, hidden: int, layers: int):
        super().__init__()
        self.beams, self.hidden, self.layers = beams, hidden, layers
        dims = [4 + 2 * beams] + [hidden] * layers
        self.body = nn.Sequential(*[m for a, b in zip(dims[:-1], dims[1:]) for m in (nn.Linear(a, b), nn.ReLU())])
        self.out = nn.Linear(dims[-1], 2)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(f))

    def __repr__(self) -> str:
        return f"NMNet(beams={self.beams}, hidden={self.hidden}, layers={self.layers})"


def rotate(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """v (..., 2) turned by ``angle`` (...)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def features(preferred, velocity, heading, scan, previous, speed: float, reach: float) -> np.ndarray:
    """N_M's inputs, in each robot's frame. Shapes: preferred, velocity (B, N, 2); heading (B, N);
    scan, previous (B, N, K) -> (B, N, 4 + 2K) float32."""
    u = rotate(preferred, -heading) / speed
    v = rotate(velocity, -heading) / speed
    return np.concatenate([u, v, scan / reach, (scan - previous) / speed], axis=-1).astype(np.float32)


SHIELD_PASSES = 3  # projections of the shield before it falls back to scaling


class LearnedModulator(Modulator):
    """N_M as the modulator M: one scan per robot per step, then the network; the previous scan is
    remembered per batch (the first step uses the current one, i.e. nothing moved)."""

    name = "learned"

    def __init__(self, net: NMNet, lidar: Lidar, speed: float, radius: float, shield: bool):
        self.net, self.lidar, self.speed, self.radius, self.shield = net.eval(), lidar, speed, radius, shield
        self.previous = None

    @staticmethod
    def for_maps(config, maps) -> "LearnedModulator":
        net, meta = load_nm(config.nm.checkpoint)
        if (meta["speed"], meta["radius"]) != (config.sim.speed, config.robot.radius):
            raise GnnnavError(f"{config.nm.checkpoint}: N_M learned for speed {meta['speed']:g} and radius {meta['radius']:g}, "
                              f"this config has {config.sim.speed:g} and {config.robot.radius:g}")
        lidar = Lidar(maps, meta["beams"], meta["range"], radius=config.robot.radius)
        return LearnedModulator(net, lidar, config.sim.speed, config.robot.radius, config.nm.shield)

    @torch.no_grad()
    def modulate(self, snapshot: Snapshot, preferred: np.ndarray) -> np.ndarray:
        active = snapshot.active.any(axis=1)
        # The scan's frame is the robot's heading (a disk's: its direction of motion, or 0).
        scan = self.lidar.scan(snapshot.position, snapshot.heading, active)
        previous = scan if self.previous is None else self.previous
        self.previous = scan
        return self.respond(snapshot, preferred, scan, previous)

    @torch.no_grad()
    def respond(self, snapshot: Snapshot, preferred: np.ndarray, scan: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """The applied velocities from given scans (``modulate`` without the scan; the data recorder's
        N_M driver shares its scans). Shapes: preferred (B, N, 2), scan, previous (B, N, K) -> (B, N, 2)."""
        f = features(preferred, snapshot.velocity, snapshot.heading, scan, previous, self.speed, self.lidar.reach)
        out = self.net(torch.from_numpy(f)).numpy().astype(np.float64) * self.speed
        v = clip_norm(rotate(out, snapshot.heading), self.speed)
        if self.shield:
            v = self.shielded(v, scan, snapshot.heading)
        return np.where(snapshot.active[..., None], v, 0.0)

    def shielded(self, v: np.ndarray, scan: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """``nm.shield``: along every beam the robot closes at most ``allowed_closing`` (half the free gap)
        in one step. The excess along the worst beam is projected out, up to ``SHIELD_PASSES`` times, so
        the motion along the obstacle stays; what still exceeds is scaled down. Own scan only.
        Shapes: v (B, N, 2), scan (B, N, K), heading (B, N) -> (B, N, 2)."""
        a = self.lidar.angles(heading)
        d = np.stack([np.cos(a), np.sin(a)], axis=-1)  # (B, N, K, 2)
        allowed = allowed_closing(scan, self.radius)
        for _ in range(SHIELD_PASSES):  # take away the worst beam's excess closing speed, keep the rest (a sidestep)
            excess = np.einsum("bnc,bnkc->bnk", v, d) - allowed
            k = excess.argmax(axis=-1)
            worst = np.take_along_axis(excess, k[..., None], axis=-1)[..., 0]
            v = v - np.maximum(worst, 0.0)[..., None] * np.take_along_axis(d, k[..., None, None], axis=2)[:, :, 0]
        closing = np.einsum("bnc,bnkc->bnk", v, d)
        with np.errstate(divide="ignore", invalid="ignore"):  # what projections left: scale down the whole velocity
            scale = np.where(closing > allowed, allowed / closing, 1.0).min(axis=-1)
        return v * scale[..., None]


CLEARANCE = 0.5  # units kept free beyond the radius along every beam by the shield's rule


def allowed_closing(scan, radius: float, clearance: float = CLEARANCE):
    """The shield's rule, also N_M's safety loss (stages/learn/modulator.py, which may keep more
    ``clearance``): the most a robot may close along each beam in one step, half its free gap (the other
    half is the other robot's, if a robot is what the beam met). A beam's gap is the least of it and its
    two neighbours' (a disk can sit between beams), less the radius and the clearance.
    Shapes: scan (..., K) -> (..., K)."""
    least = np.minimum(scan, np.minimum(np.roll(scan, 1, axis=-1), np.roll(scan, -1, axis=-1)))
    return np.maximum(least - radius - clearance, 0.0) / 2


def save_nm(path, net: NMNet, optimizer, meta: dict) -> None:
    """N_M's checkpoint: weights, optimizer, and ``meta`` (beams, range, speed, hidden, layers, epoch, ...)."""
    import io

    from stages.artefacts import atomic_write_bytes

    buf = io.BytesIO()
    torch.save({"kind": "gnnnav/nm", "state_dict": net.state_dict(), "optimizer": optimizer.state_dict(), "meta": meta}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_nm(path) -> tuple[NMNet, dict]:
    """(network, meta) of an N_M checkpoint; a missing or foreign file is one line."""
    from stages.artefacts.checkpoint import check_weights, torch_load

    if not path:
        raise GnnnavError("nm.checkpoint: no N_M checkpoint given (train one with gnnnav modulator train)")
    ck = torch_load(path, "gnnnav modulator train")
    if ck.get("kind") != "gnnnav/nm":
        raise GnnnavError(f"{path}: not an N_M checkpoint (gnnnav modulator train writes them)")
    m = ck.get("meta")
    missing = [k for k in ("beams", "hidden", "layers") if not isinstance(m, dict) or not isinstance(m.get(k), int)]
    if missing or "state_dict" not in ck or "optimizer" not in ck:
        raise GnnnavError(f"{path}: N_M checkpoint lacks {f'meta.{missing[0]}' if missing else 'state_dict or optimizer'}; "
                          "retrain with gnnnav modulator train")
    check_weights(path, ck["state_dict"], "gnnnav modulator train", "lower nm.lr")
    net = NMNet(m["beams"], m["hidden"], m["layers"])
    try:
        net.load_state_dict(ck["state_dict"])
    except RuntimeError as e:
        raise GnnnavError(f"{path}: weights do not fit an N_M of {m['beams']} beams, hidden {m['hidden']}, "
                          f"{m['layers']} layers ({str(e).splitlines()[0][:120]}); retrain with gnnnav modulator train") from None
    return net, m | {"optimizer": ck["optimizer"]}
