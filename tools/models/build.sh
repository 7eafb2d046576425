#!/usr/bin/env bash
# Rebuilds services/portrait-service/models/*.onnx from the MediaPipe 0.10.14 wheel on PyPI and
# the reference fixtures the Rust model test compares against (tests/fixtures/models/).
# Needs python3.11 (the wheel is cp311) and the PyPI registry; everything goes into a venv.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
work="${WORK:-$(mktemp -d)}"
venv="${VENV:-$work/venv}"
wheel_sha=a807328339e7356fda0bb14df12fedbf1d33bdf81649c5f8666b0026b1cc30b4
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null || py=python3

"$py" -m venv "$venv"
"$venv/bin/pip" install -q numpy==1.26.4 protobuf==4.25.9 onnx==1.16.2 tflite==2.18.0 \
    tflite-runtime==2.14.0 onnxruntime pillow absl-py attrs flatbuffers \
    opencv-python-headless==4.10.0.84 matplotlib
cd "$work"
"$venv/bin/pip" download -q --no-deps mediapipe==0.10.14 -d .
whl=$(ls mediapipe-0.10.14-*.whl)
echo "$wheel_sha  $whl" | sha256sum -c -
# The segmentation reference runs MediaPipe itself; its other dependencies are not needed here.
"$venv/bin/pip" install -q --no-deps "$whl"
python3 -m zipfile -e "$whl" wheel >/dev/null

mods="$work/wheel/mediapipe/modules"
out="$root/services/portrait-service/models"
for m in face_detection/face_detection_short_range face_landmark/face_landmark \
         selfie_segmentation/selfie_segmentation; do
    "$venv/bin/python" "$root/tools/models/tflite2onnx.py" "$mods/$m.tflite" "$out/$(basename "$m").onnx"
done
cp wheel/mediapipe-0.10.14.dist-info/LICENSE "$out/LICENSE-mediapipe"
"$venv/bin/python" "$root/tools/models/reference.py" "$mods" "$out" "$root/tests/fixtures" \
    "$root/tests/fixtures/models"
ls -l "$out"
