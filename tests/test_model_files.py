"""core.model_files: which model runs, the cache key of its content, and the bundled model's terms."""
from __future__ import annotations

import os
import shutil

from blender_addon.core.model_files import BUNDLED_MODEL_LICENCE, model_fingerprint


def test_the_fingerprint_follows_the_content_not_the_name_or_time(tmp_path, stand_in_model):
    original = tmp_path / "wolf.onnx"
    shutil.copyfile(stand_in_model, original)
    copy = tmp_path / "copy.onnx"
    shutil.copyfile(stand_in_model, copy)
    assert model_fingerprint(original) == model_fingerprint(copy) == model_fingerprint(str(copy))

    # Replaced in place: one byte changed, the same size and the same modification time.
    stat = original.stat()
    data = bytearray(original.read_bytes())
    data[len(data) // 2] ^= 0xFF
    original.write_bytes(bytes(data))
    os.utime(original, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert original.stat().st_mtime_ns == stat.st_mtime_ns and original.stat().st_size == stat.st_size
    assert model_fingerprint(original) != model_fingerprint(copy)


def test_an_unreadable_model_has_no_fingerprint(tmp_path):
    assert model_fingerprint(tmp_path / "missing.onnx") is None
    assert model_fingerprint(tmp_path) is None  # a folder


def test_the_bundled_model_licence_is_one_plain_sentence():
    text = BUNDLED_MODEL_LICENCE
    assert text.endswith(".") and "\n" not in text and text.count(". ") == 0
    for words in ("research and education", "University of Edinburgh", "GPL", "not the model"):
        assert words in text
