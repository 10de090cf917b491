"""OpenCV SIFT into the compact feature record the store keeps (144 bytes per feature)."""

import math

import cv2
import numpy as np

from geolocate.errors import GeolocateError

DEFAULT_MAX_FEATURES = 1000  # the paper's average per database image

# 128 uint8 descriptor values + keypoint x, y (pixels of the downscaled image),
# angle (radians, OpenCV's orientation) and size.
FEATURE_DTYPE = np.dtype(
    [("desc", np.uint8, (128,)), ("x", "<f4"), ("y", "<f4"), ("angle", "<f4"), ("size", "<f4")]
)


def extract(gray: np.ndarray, max_features: int = DEFAULT_MAX_FEATURES) -> np.ndarray:
    """SIFT keypoints and descriptors of a grayscale uint8 image, strongest first.

    OpenCV returns float32 descriptors whose values are integers 0-255 (it saturates them to
    bytes internally); that is checked on every image, so uint8 storage loses nothing.
    """
    sift = cv2.SIFT_create(nfeatures=max_features)  # type: ignore[attr-defined]
    keypoints, descriptors = sift.detectAndCompute(gray, None)
    out = np.zeros(len(keypoints), dtype=FEATURE_DTYPE)
    if not keypoints:
        return out
    if not (
        np.array_equal(descriptors, np.rint(descriptors))
        and descriptors.min() >= 0
        and descriptors.max() <= 255
    ):
        raise GeolocateError(
            f"OpenCV {cv2.__version__} returned SIFT descriptors that are not integers 0-255: "
            "uint8 storage would lose precision; report this with your OpenCV version"
        )
    out["desc"] = descriptors
    out["x"] = [kp.pt[0] for kp in keypoints]
    out["y"] = [kp.pt[1] for kp in keypoints]
    out["angle"] = [math.radians(kp.angle) for kp in keypoints]
    out["size"] = [kp.size for kp in keypoints]
    # nfeatures keeps the best by response but can exceed it on ties: sort and cap exactly
    # (stable sort: equal responses keep OpenCV's deterministic order).
    order = np.argsort([-kp.response for kp in keypoints], kind="stable")
    return out[order[:max_features]]
