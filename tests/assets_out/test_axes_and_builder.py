"""The Z-up -> Y-up conversion and the glTF builder/reader round trip."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from assets_out.axes import (
    R_YUP_FROM_ZUP,
    quat_xyzw_to_wxyz,
    quat_yup_to_zup,
    quat_zup_to_yup,
    yup_to_zup,
    zup_to_yup,
)
from assets_out.gltf_builder import ARRAY_BUFFER, GltfBuilder, read_accessor, read_glb, read_view_bytes


def test_zup_to_yup_maps_up_to_up_and_is_a_proper_rotation():
    assert np.allclose(zup_to_yup([0, 0, 1]), [0, 1, 0])  # up stays up
    assert np.allclose(zup_to_yup([1, 0, 0]), [1, 0, 0])  # vehicle forward stays +x
    assert np.allclose(zup_to_yup([0, 1, 0]), [0, 0, -1])  # left (Z-up y) becomes -z
    assert np.isclose(np.linalg.det(R_YUP_FROM_ZUP), 1.0)
    p = np.random.default_rng(0).normal(size=(10, 3))
    assert np.allclose(yup_to_zup(zup_to_yup(p)), p)


def test_quaternion_conversion_equals_conjugating_the_matrix():
    q = Rotation.random(20, random_state=1).as_quat()
    q_y = quat_zup_to_yup(q)
    C = R_YUP_FROM_ZUP
    for a, b in zip(q, q_y):
        assert np.allclose(Rotation.from_quat(b).as_matrix(), C @ Rotation.from_quat(a).as_matrix() @ C.T, atol=1e-12)
    assert np.allclose(quat_yup_to_zup(q_y), q)


def test_usd_quaternion_order_is_real_first():
    assert quat_xyzw_to_wxyz([0.0, 0.0, np.sin(0.5), np.cos(0.5)]) == pytest.approx((np.cos(0.5), 0, 0, np.sin(0.5)))


def test_glb_round_trip_of_accessors_images_and_extras():
    b = GltfBuilder(asset_extras={"permo": {"k": 1}})
    pos = np.arange(12, dtype=np.float32).reshape(4, 3)
    idx = np.array([0, 1, 2, 0, 2, 3], dtype=np.uint32)
    a_pos = b.add_accessor(pos, ARRAY_BUFFER, minmax=True)
    a_idx = b.add_accessor(idx)
    img = b.add_image_png(b"\x89PNG fake bytes", name="atlas")
    data = b.to_glb()
    assert len(data) % 4 == 0
    doc, binary = read_glb(data)
    assert doc["asset"]["version"] == "2.0" and doc["asset"]["extras"] == {"permo": {"k": 1}}
    assert np.array_equal(read_accessor(doc, binary, a_pos), pos)
    assert np.array_equal(read_accessor(doc, binary, a_idx), idx)
    assert doc["accessors"][a_pos]["min"] == [0.0, 1.0, 2.0] and doc["accessors"][a_pos]["max"] == [9.0, 10.0, 11.0]
    assert read_view_bytes(doc, binary, doc["images"][img]["bufferView"]) == b"\x89PNG fake bytes"
    for v in doc["bufferViews"]:
        assert v["byteOffset"] % 4 == 0


def test_read_glb_rejects_garbage():
    with pytest.raises(ValueError):
        read_glb(b"not a glb file at all, no")
