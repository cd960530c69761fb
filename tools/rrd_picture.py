"""A picture of what a `motiongs ... --rerun FILE.rrd` recording holds, drawn from the recording
itself (read back with the Rerun SDK's own reader), for the README.

    python -m venv venv && venv/bin/pip install rerun-sdk==0.36.3
    venv/bin/python tools/rrd_picture.py run.rrd docs/rerun.png

Left: the last logged map (`world/map` centres with their colours) and the camera trajectory
(`world/camera`), seen obliquely from above. Right: the last input image (`world/camera/image/rgb`)
over the last rendered view (`rendered/rgb`) and its depth (`rendered/depth`).
"""

import sys

import numpy as np
import rerun.experimental as rx
from PIL import Image, ImageDraw


def last_rows(path):
    """The last row of every entity of the recording, as {entity: {column: value}}."""
    reader = rx.RrdReader(path)
    rows, poses = {}, []
    for chunk in reader.stream(store=reader.recordings()[0]):
        rb = chunk.to_record_batch()
        # Component columns only (the time columns need pandas to convert).
        batch = {f.name: rb.column(f.name).to_pylist() for f in rb.schema if ":" in f.name}
        n = chunk.num_rows
        if n == 0:
            continue
        rows[chunk.entity_path] = {k: v[n - 1] for k, v in batch.items()}
        if chunk.entity_path == "/world/camera":
            poses.extend(t[0] if t and isinstance(t[0], list) else t for t in batch["Transform3D:translation"])
    return rows, np.array(poses, dtype=np.float64).reshape(-1, 3)


def image(row, prefix):
    fmt = row[f"{prefix}:format"][0]
    w, h = fmt["width"], fmt["height"]
    buf = np.array(row[f"{prefix}:buffer"][0], dtype=np.uint8)
    if prefix == "DepthImage":
        d = buf.view("<u2").reshape(h, w).astype(np.float64)
        valid = d > 0
        lo, hi = (np.percentile(d[valid], 2), np.percentile(d[valid], 98)) if valid.any() else (0, 1)
        g = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
        rgb = np.stack([255 * g, 255 * (1 - abs(2 * g - 1)), 255 * (1 - g)], -1) * valid[..., None]
        return Image.fromarray(rgb.astype(np.uint8))
    return Image.fromarray(buf.reshape(h, w, 3))


def map_view(points, colours, poses, size):
    """Points seen from above and behind the trajectory (world: x right, y down, z forward)."""
    centre = 0.5 * (np.median(points, axis=0) + poses.mean(axis=0)) if len(poses) else np.median(points, axis=0)
    yaw, pitch = np.radians(-35.0), np.radians(-50.0)
    ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    rx_ = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    rot = rx_ @ ry
    eye = centre + rot.T @ np.array([0.0, 0.0, -2.6 * np.percentile(np.linalg.norm(points - centre, axis=1), 90)])
    def project(p):
        c = (p - eye) @ rot.T
        z = np.maximum(c[:, 2], 1e-3)
        f = 0.9 * size[0]
        return np.stack([f * c[:, 0] / z + size[0] / 2, f * c[:, 1] / z + size[1] / 2], -1), z
    canvas = Image.new("RGB", size, (24, 24, 28))
    draw = ImageDraw.Draw(canvas)
    uv, z = project(points)
    for i in np.argsort(-z):  # far to near
        x, y = uv[i]
        draw.rectangle([x - 1, y - 1, x + 1, y + 1], fill=tuple(int(v) for v in colours[i]))
    if len(poses) > 1:
        t, _ = project(poses)
        draw.line([tuple(p) for p in t], fill=(230, 60, 40), width=3)
        for p in t:
            draw.ellipse([p[0] - 4, p[1] - 4, p[0] + 4, p[1] + 4], outline=(255, 220, 60), width=2)
    return canvas


def main(rrd, out):
    rows, poses = last_rows(rrd)
    m = rows["/world/map"]
    points = np.array(m["Points3D:positions"], dtype=np.float64).reshape(-1, 3)
    packed = np.array(m["Points3D:colors"], dtype=np.uint32)
    colours = np.stack([(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255], -1)
    rgb = image(rows["/world/camera/image/rgb"], "Image")
    rendered = image(rows["/rendered/rgb"], "Image")
    depth = image(rows["/rendered/depth"], "DepthImage")
    side = rgb.width * 2
    panel_h = rgb.height * 2
    h = 3 * panel_h
    left = map_view(points, colours, poses, (int(h * 1.3), h))
    sheet = Image.new("RGB", (left.width + side, h), (0, 0, 0))
    sheet.paste(left, (0, 0))
    for k, img in enumerate([rgb, rendered, depth]):
        sheet.paste(img.resize((side, panel_h), Image.NEAREST), (left.width, k * panel_h))
    sheet.save(out)
    print(f"{out}: {len(points)} map points, {len(poses)} camera poses")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
