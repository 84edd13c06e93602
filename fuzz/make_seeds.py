#!/usr/bin/env python3
"""Writes the seed corpora (fuzz/corpus/<target>/) from small files built
here and from the repository's test files. Needs only the Python standard
library and a release build of ttt-studio (for the scene formats):

    cargo build --release -p ttt-studio && python3 fuzz/make_seeds.py
"""
import io
import json
import os
import struct
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")
STUDIO = os.path.join(ROOT, "target", "release", "ttt-studio")
sys.path.insert(0, os.path.join(ROOT, "tests", "data"))


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def tiny_ply(n=6, degree=1, encoding="binary_little_endian"):
    rest = 3 * ((degree + 1) ** 2 - 1)
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(rest)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    head = f"ply\nformat {encoding} 1.0\nelement vertex {n}\n"
    head += "".join(f"property float {p}\n" for p in names) + "end_header\n"
    rows = []
    for i in range(n):
        row = [0.3 * i, -0.2 * i, 0.1, 0.5, -0.2, 0.1] + [0.05 * ((i + j) % 5 - 2) for j in range(rest)]
        row += [1.0 - 0.3 * i, -3.0, -2.5, -3.2, 1.0, 0.1 * i, 0.0, 0.2]
        rows.append(row)
    if encoding == "ascii":
        return (head + "".join(" ".join(f"{v:g}" for v in r) + "\n" for r in rows)).encode()
    fmt = ("<" if encoding == "binary_little_endian" else ">") + "f" * len(names)
    return head.encode() + b"".join(struct.pack(fmt, *r) for r in rows)


def scenes():
    tmp = os.path.join(CORPUS, ".tmp")
    os.makedirs(tmp, exist_ok=True)
    for enc in ["ascii", "binary_little_endian", "binary_big_endian"]:
        put("ply", f"tiny-{enc}.ply", tiny_ply(encoding=enc))
    put("ply", "tiny-sh0.ply", tiny_ply(degree=0))
    put("ply", "truncated.ply", open(os.path.join(ROOT, "tests", "data", "truncated.ply"), "rb").read())
    src = os.path.join(tmp, "src.ply")
    with open(src, "wb") as f:
        f.write(tiny_ply())
    for target, name in [("ply", "tiny.compressed.ply"), ("splat", "tiny.splat"), ("glb", "tiny.glb"), ("spz", "tiny.spz")]:
        out = os.path.join(tmp, name)
        subprocess.run([STUDIO, "convert", src, out], check=True, capture_output=True)
        put(target, name, open(out, "rb").read())
    for f in os.listdir(tmp):
        os.remove(os.path.join(tmp, f))
    os.rmdir(tmp)


def colmap():
    # cameras: count, then id, model (1 = PINHOLE), width, height, 4 params
    cams = struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, 1, 64, 48) + struct.pack("<4d", 50, 50, 32, 24)
    put("colmap_binary", "cameras.bin", b"\x00" + cams)
    # images: count, then id, qvec, tvec, camera id, name\0, 2D point count, points (x, y, id)
    img = struct.pack("<i4d3di", 1, 1, 0, 0, 0, 0.1, 0.2, 0.3, 1) + b"000.png\x00"
    img += struct.pack("<Q", 1) + struct.pack("<ddq", 3.0, 4.0, 7)
    put("colmap_binary", "images.bin", b"\x01" + struct.pack("<Q", 1) + img)
    # points: count, then id, xyz, rgb, error, track length, (image id, point2d idx) pairs
    pt = struct.pack("<Q3d3Bd", 7, 0.1, 0.2, 0.3, 200, 100, 50, 0.5) + struct.pack("<Q", 1) + struct.pack("<ii", 1, 0)
    put("colmap_binary", "points3D.bin", b"\x02" + struct.pack("<Q", 1) + pt)
    put("colmap_text", "cameras.txt", "\x00# Camera list\n1 PINHOLE 64 48 50 50 32 24\n2 OPENCV 64 48 50 50 32 24 0.01 0 0 0\n")
    put("colmap_text", "images.txt", "\x01# Image list\n1 1 0 0 0 0.1 0.2 0.3 1 000.png\n3.0 4.0 7\n")
    put("colmap_text", "points3D.txt", "\x02# 3D points\n7 0.1 0.2 0.3 200 100 50 0.5 1 0\n")


def cameras():
    frame = {"file_path": "images/000.png", "transform_matrix": [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]]}
    put("transforms_json", "nerfstudio.json", json.dumps({"fl_x": 50, "fl_y": 50, "cx": 32, "cy": 24, "w": 64, "h": 48, "frames": [frame]}))
    put("transforms_json", "blender.json", json.dumps({"camera_angle_x": 0.69, "frames": [dict(frame, file_path="./images/000")]}))
    put("transforms_json", "distorted.json", json.dumps({"fl_x": 50, "fl_y": 50, "cx": 32, "cy": 24, "w": 64, "h": 48, "k1": 0.01, "camera_model": "OPENCV", "frames": [frame]}))
    put("opencv_cameras_json", "procedural.json", open(os.path.join(ROOT, "assets", "scenes", "procedural-objects", "opencv_cameras.json")).read()[:3000].rsplit("},", 1)[0] + "}]}")
    put("opencv_cameras_json", "one.json", json.dumps({"frames": [{"w": 64, "h": 48, "fx": 50, "fy": 50, "cx": 32, "cy": 24, "w2c": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]], "file_path": "images/000.png"}]}))


def checkpoints():
    def safetensors(tensors):
        header, body = {}, b""
        for name, (shape, values) in tensors.items():
            raw = struct.pack(f"<{len(values)}f", *values)
            header[name] = {"dtype": "F32", "shape": shape, "data_offsets": [len(body), len(body) + len(raw)]}
            body += raw
        h = json.dumps(header).encode()
        return struct.pack("<Q", len(h)) + h + body

    tensors = {"input_layernorm.weight": ([4], [1, 1, 1, 1]), "blocks.0.w.weight": ([2, 3], [0.5] * 6)}
    put("safetensors", "tiny.safetensors", safetensors(tensors))
    eye = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 2, 0, 0, 0, 1]
    inputs = {
        "image": ([1, 2, 3, 4, 4], [0.5] * 96),
        "fxfycxcy": ([1, 2, 4], [4, 4, 2, 2] * 2),
        "c2w": ([1, 2, 4, 4], eye * 2),
        "virtual_fxfycxcy": ([1, 1, 4], [4, 4, 2, 2]),
        "virtual_c2w": ([1, 1, 4, 4], eye),
        "virtual_input_indices": ([1, 1], [0]),
    }
    put("forward_inputs", "tiny.safetensors", safetensors(inputs))
    import make_official_layout_pt as pt
    src = os.path.join(CORPUS, "tiny.safetensors")
    with open(src, "wb") as f:
        f.write(safetensors(tensors))
    out = os.path.join(CORPUS, "tiny.pt")
    pt.main(src, out)
    put("pt_checkpoint", "official-layout.pt", open(out, "rb").read())
    os.remove(src)
    os.remove(out)
    cfg = open(os.path.join(ROOT, "assets", "models", "tttlrm-small", "config.json")).read()
    put("model_config", "bundled.json", "\x00" + cfg)
    put("model_config", "parity.json", "\x00" + open(os.path.join(ROOT, "tests", "fixtures", "tttlrm-parity", "full_sh0", "config.json")).read())
    yaml = "model:\n  class_name: tttLRM\n  transformer:\n    d: 64\n    n_layer: 2\n    attn_head_dim: 32\n    lact_head_dim: 64\n  image_tokenizer:\n    patch_size: 8\n  gaussians:\n    sh_degree: 0\n  ref: ${model.transformer.d}\ntraining:\n  num_views: 4\n  num_input_views: 2\n"
    put("model_config", "official-like.yaml", "\x01" + yaml)


def images():
    d = os.path.join(ROOT, "assets", "scenes", "procedural-objects", "images")
    for name in sorted(os.listdir(d))[:2]:
        put("image", name, open(os.path.join(d, name), "rb").read())


if __name__ == "__main__":
    scenes()
    colmap()
    cameras()
    checkpoints()
    images()
    for t in sorted(os.listdir(CORPUS)):
        files = os.listdir(os.path.join(CORPUS, t))
        print(t, len(files), "seeds,", sum(os.path.getsize(os.path.join(CORPUS, t, f)) for f in files), "bytes")
