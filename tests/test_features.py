"""Photo decoding, SIFT records and feature shards on real pixels."""

import cv2
import numpy as np
import pytest
from photos import bomb, photo, truncated
from PIL import Image

from geolocate.errors import RejectedItem
from geolocate.features.image import load_gray
from geolocate.features.sift import FEATURE_DTYPE, extract
from geolocate.features.store import CorruptShard, open_shard, write_shard


def test_sift_descriptors_are_bytes_in_disguise() -> None:
    """The uint8 storage claim, checked against OpenCV's own float output."""
    gray = cv2.imread(str(photo("lund", "01.jpg")), cv2.IMREAD_GRAYSCALE)
    _, floats = cv2.SIFT_create(nfeatures=500).detectAndCompute(gray, None)  # type: ignore[attr-defined]
    assert floats.dtype == np.float32
    assert np.array_equal(floats, np.rint(floats))
    assert floats.min() >= 0 and floats.max() <= 255
    records = extract(gray, 500)
    assert records.dtype == FEATURE_DTYPE and records.dtype.itemsize == 144
    assert len(records) == 500
    assert {tuple(r) for r in records["desc"]} == {tuple(f) for f in floats.astype(np.uint8)}
    assert (np.abs(records["angle"]) <= 2 * np.pi).all()


def test_large_photo_is_downscaled_to_max_side() -> None:
    loaded = load_gray(photo("brighton", "DJI_0018.JPG"), max_side=1024)
    assert (loaded.width, loaded.height) == (4000, 2250)
    assert max(loaded.gray.shape) == 1024
    assert loaded.gray.shape == (576, 1024)


def test_exif_orientation_is_applied(tmp_path) -> None:  # type: ignore[no-untyped-def]
    src = photo("lund", "01.jpg")
    rotated = tmp_path / "rotated.jpg"
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 clockwise to display"
    with Image.open(src) as img:
        img.save(rotated, exif=exif, quality=100, subsampling=0)
    plain = load_gray(src)
    turned = load_gray(rotated)
    assert (turned.width, turned.height) == (plain.height, plain.width)
    expected = np.rot90(plain.gray, k=-1)
    assert turned.gray.shape == expected.shape
    assert np.abs(turned.gray.astype(int) - expected.astype(int)).mean() < 3  # JPEG re-encode


def test_truncated_jpeg_is_rejected_though_opencv_accepts_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = truncated(photo("lund", "01.jpg"), tmp_path / "half.jpg")
    assert cv2.imread(str(bad)) is not None  # the trap: OpenCV returns an image
    with pytest.raises(RejectedItem) as err:
        load_gray(bad)
    assert err.value.reason == "truncated" and str(bad) in str(err.value)


def test_decompression_bomb_is_refused_before_decoding(tmp_path) -> None:  # type: ignore[no-untyped-def]
    big = bomb(tmp_path / "bomb.png")
    assert big.stat().st_size < 1_000_000
    with pytest.raises(RejectedItem, match="exceeds the 120 MP limit") as err:
        load_gray(big)
    assert err.value.reason == "too-large"


def test_shard_round_trip_and_damage_detection(tmp_path) -> None:  # type: ignore[no-untyped-def]
    records = extract(load_gray(photo("lund", "03.jpg")).gray, 1000)
    shard = write_shard(tmp_path, 7, records)
    assert shard.path.startswith("features/collection-7/") and shard.n_features == len(records)
    assert shard.n_bytes / shard.n_features <= 150  # bytes on disk per feature, with keypoints
    back = open_shard(tmp_path, shard.path, shard.sha256)
    assert np.array_equal(back, records)
    assert not list((tmp_path / "features" / "collection-7").glob("*.tmp"))

    raw = bytearray((tmp_path / shard.path).read_bytes())
    raw[-7] ^= 0xFF
    (tmp_path / shard.path).write_bytes(bytes(raw))
    with pytest.raises(CorruptShard, match="does not match its checksum"):
        open_shard(tmp_path, shard.path, shard.sha256)
    (tmp_path / shard.path).unlink()
    with pytest.raises(CorruptShard, match="missing"):
        open_shard(tmp_path, shard.path)
