"""The observation encoders compute what the originals compute, under the originals' names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from dexdash.policy.nn.encoders import (
    CropRandomizer,
    PointNet,
    ResNet18,
    ResNet18Conv,
    SpatialSoftmax,
    VisualCore,
    center_crop,
    replace_bn_with_gn,
)
from tests.helpers.seeded import seeded_tensor

TORCHVISION = Path(__file__).resolve().parents[1] / "fixtures" / "torchvision" / "resnet18.npz"


def _seeded(module: nn.Module, prefix: str = "") -> nn.Module:
    with torch.no_grad():
        for name, tensor in module.state_dict().items():
            if tensor.is_floating_point():
                tensor.copy_(torch.from_numpy(seeded_tensor(prefix + name, tensor.shape)))
    return module.eval()


@pytest.fixture(scope="module")
def torchvision_resnet18():
    with np.load(TORCHVISION) as f:
        return {k: f[k] for k in f.files}


def test_resnet18_has_torchvisions_state_dict(torchvision_resnet18):
    fixture = torchvision_resnet18
    names = [str(n) for n in fixture["names"]]
    ours = ResNet18().state_dict()
    assert list(ours) == names
    for name in names:
        assert tuple(ours[name].shape) == tuple(fixture[f"shape/{name}"]), name


def test_resnet18_computes_what_torchvision_computes(torchvision_resnet18):
    torch.set_num_threads(1)
    fixture = torchvision_resnet18
    net = _seeded(ResNet18())
    x = torch.from_numpy(fixture["input"])
    with torch.no_grad():
        np.testing.assert_allclose(net(x).numpy(), fixture["logits"], rtol=0, atol=1e-5)
        # robomimic's ResNet18Conv is the trunk: the same weights under nets.<i>.
        conv = ResNet18Conv()
        conv.nets.load_state_dict(
            {k: v for k, v in zip(conv.nets.state_dict(), net.state_dict().values(), strict=False)}
        )
        np.testing.assert_allclose(conv.eval()(x).numpy(), fixture["trunk"], rtol=0, atol=1e-5)


def test_resnet18conv_names_and_other_input_channels():
    conv = ResNet18Conv(input_channel=6)
    state = conv.state_dict()
    assert state["nets.0.weight"].shape == (64, 6, 7, 7)
    assert "nets.1.running_mean" in state and "nets.4.0.conv1.weight" in state
    assert "nets.5.0.downsample.0.weight" in state and "nets.7.1.bn2.weight" in state
    assert conv(torch.zeros(1, 6, 76, 76)).shape == (1, 512, 3, 3)
    assert ResNet18Conv.output_shape([6, 76, 76]) == [512, 3, 3]


def test_spatial_softmax_finds_a_peak():
    pool = SpatialSoftmax([4, 5, 7], num_kp=None, temperature=0.01)
    feature = torch.zeros(1, 4, 5, 7)
    feature[0, 2, 4, 0] = 10.0  # bottom-left of channel 2
    keypoints = pool(feature)
    assert keypoints.shape == (1, 4, 2)
    np.testing.assert_allclose(keypoints[0, 2].numpy(), [-1.0, 1.0], atol=1e-4)
    # A flat map's expectation is the centre.
    np.testing.assert_allclose(keypoints[0, 0].numpy(), [0.0, 0.0], atol=1e-6)
    names = set(SpatialSoftmax([512, 3, 3]).state_dict())
    assert names == {"nets.weight", "nets.bias", "temperature", "pos_x", "pos_y"}


def test_visual_core_registers_its_parts_twice_as_robomimic():
    core = VisualCore([3, 76, 76])
    names = set(core.state_dict())
    assert "backbone.nets.0.weight" in names and "nets.0.nets.0.weight" in names
    assert "pool.pos_x" in names and "nets.1.pos_x" in names
    assert "nets.3.weight" in names and core.state_dict()["nets.3.weight"].shape == (64, 64)
    assert core.eval()(torch.zeros(2, 3, 76, 76)).shape == (2, 64)


def test_center_crop_takes_robomimics_rows():
    images = torch.arange(2 * 3 * 9 * 8, dtype=torch.float32).reshape(2, 3, 9, 8)
    crop = center_crop(images, 6, 5)
    # int((9 - 6) / 2) = 1 and int((8 - 5) / 2) = 1
    assert torch.equal(crop, images[..., 1:7, 1:6])
    randomizer = CropRandomizer(6, 5).eval()
    assert torch.equal(randomizer(images), crop)
    randomizer.train()
    torch.manual_seed(0)
    crops = randomizer(images)
    assert crops.shape == (2, 3, 6, 5)
    for b in range(2):  # every training crop is a window of its own image
        found = any(
            torch.equal(crops[b], images[b, :, r : r + 6, c : c + 5])
            for r in range(4)
            for c in range(4)
        )
        assert found


def test_pointnet_has_dexcaps_layout_and_ignores_point_order():
    net = _seeded(PointNet())
    assert [tuple(v.shape) for k, v in net.state_dict().items() if k.endswith("weight")] == [
        (32, 6, 1),
        (64, 32, 1),
        (128, 64, 1),
        (256, 128, 1),
        (64, 256),
    ]
    assert set(net.state_dict()) >= {"layers.0.weight", "layers.6.bias", "fc_layers.0.weight"}
    points = torch.rand(2, 500, 6, generator=torch.Generator().manual_seed(0))
    shuffled = points[:, torch.randperm(500, generator=torch.Generator().manual_seed(1))]
    with torch.no_grad():
        out = net(points)
        assert out.shape == (2, 64)
        torch.testing.assert_close(net(shuffled), out, rtol=0, atol=1e-6)


def test_replace_bn_with_gn_uses_sixteen_channels_a_group():
    core = replace_bn_with_gn(VisualCore([3, 84, 84]))
    norms = [m for m in core.modules() if isinstance(m, nn.GroupNorm)]
    assert norms and not any(isinstance(m, nn.BatchNorm2d) for m in core.modules())
    assert {(m.num_groups, m.num_channels) for m in norms} == {
        (4, 64),
        (8, 128),
        (16, 256),
        (32, 512),
    }
    # backbone and nets.0 are one module: the swap shows under both names.
    assert "backbone.nets.1.running_mean" not in core.state_dict()
    assert "nets.0.nets.1.weight" in core.state_dict()
