#!/usr/bin/env python3
"""Writes the reference fixtures the Rust model test compares against.

For a few public-domain photos: the exact model input (PNG, RGB, model size) and the output of
the reference runtime on it: TensorFlow Lite (tflite-runtime) for the face detector and the face
mesh; MediaPipe's own SelfieSegmentation solution for the segmenter (its transposed-convolution
op is a MediaPipe custom op that plain TensorFlow Lite cannot run). Also checks the ONNX files
against the same references with onnxruntime, so a bad conversion fails here first.

usage: reference.py MODULES_DIR ONNX_DIR PHOTOS_DIR OUT_DIR
"""
import json
import os
import sys

import numpy as np
import onnxruntime as ort
from PIL import Image
from tflite_runtime.interpreter import Interpreter

MODELS = {
    # name: (tflite path under modules/, input side, input range)
    "face_detection_short_range": ("face_detection/face_detection_short_range.tflite", 128, (-1.0, 1.0)),
    "face_landmark": ("face_landmark/face_landmark.tflite", 192, (0.0, 1.0)),
    "selfie_segmentation": ("selfie_segmentation/selfie_segmentation.tflite", 256, (0.0, 1.0)),
}
# Photo, and the square region (fractions of the photo: x0, y0, side as a share of the width)
# each model sees: the whole photo for the detector and segmenter, the face for the mesh.
PHOTOS = {
    "skimage_astronaut_eileen_collins.jpg": {"face": (0.27, 0.06, 0.30)},
    "matplotlib_grace_hopper.jpg": {"face": (0.22, 0.12, 0.56)},
}
TOLERANCE = 2e-3  # max |difference| relative to the output's largest magnitude


def model_input(photo, name, side):
    img = Image.open(photo).convert("RGB")
    w, h = img.size
    if name == "face_landmark":
        x0, y0, s = PHOTOS[os.path.basename(photo)]["face"]
        box = (x0 * w, y0 * h, x0 * w + s * w, y0 * h + s * w)
    else:
        short = min(w, h)
        box = ((w - short) / 2, (h - short) / 2, (w + short) / 2, (h + short) / 2)
    return img.resize((side, side), Image.BILINEAR, box=box)


def tensor(img, rng):
    lo, hi = rng
    x = np.asarray(img, np.float32) / 255.0 * (hi - lo) + lo
    return x[None]


def main():
    modules, onnx_dir, photos, out = sys.argv[1:5]
    os.makedirs(out, exist_ok=True)
    manifest = {"tolerance": TOLERANCE, "cases": []}
    for photo in PHOTOS:
        stem = os.path.splitext(photo)[0]
        for name, (path, side, rng) in MODELS.items():
            img = model_input(os.path.join(photos, photo), name, side)
            png = f"{stem}.{name}.png"
            img.save(os.path.join(out, png))
            x = tensor(np.asarray(Image.open(os.path.join(out, png))), rng)
            if name == "selfie_segmentation":
                import mediapipe as mp

                with mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0) as s:
                    mask = s.process(np.asarray(img)).segmentation_mask
                refs = {"activation_10": mask.astype(np.float32)[None, :, :, None]}
            else:
                it = Interpreter(os.path.join(modules, path))
                it.allocate_tensors()
                it.set_tensor(it.get_input_details()[0]["index"], x)
                it.invoke()
                refs = {d["name"]: it.get_tensor(d["index"]) for d in it.get_output_details()}
            sess = ort.InferenceSession(os.path.join(onnx_dir, f"{name}.onnx"))
            got = sess.run(None, {sess.get_inputs()[0].name: x.transpose(0, 3, 1, 2).copy()})
            outputs = []
            for o, meta in zip(got, sess.get_outputs()):
                ref = refs[meta.name]
                scale = float(np.abs(ref).max()) or 1.0
                err = float(np.abs(o.reshape(ref.shape) - ref).max()) / scale
                if err > TOLERANCE:
                    sys.exit(f"{photo} {name} {meta.name}: ONNX differs from the reference by {err:.2e}")
                raw = f"{stem}.{name}.{meta.name}.f32"
                ref.astype("<f4").tofile(os.path.join(out, raw))
                outputs.append({"name": meta.name, "file": raw, "len": int(ref.size), "scale": scale})
                print(f"{photo} {name} {meta.name}: onnxruntime vs reference {err:.2e} of {scale:.3g}")
            manifest["cases"].append({"model": name, "input": png, "range": rng, "outputs": outputs})
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)


if __name__ == "__main__":
    main()
