import torch

from minireg.frames import H0_to_cam_T_m2c, cam_T_m2c_to_H0
from minireg.lie import transform_points
from minireg.lie_sampling import random_se3


def test_conversion_round_trips_and_maps_source_onto_model():
    g = torch.Generator().manual_seed(0)
    cam_T_m2c = random_se3(5, trans_scale=0.8, generator=g, dtype=torch.float64)
    model = 0.1 * torch.randn(5, 50, 3, generator=g, dtype=torch.float64)
    p_cam = transform_points(cam_T_m2c, model)
    centroid = p_cam.mean(1)
    source = p_cam - centroid[:, None]
    H0 = cam_T_m2c_to_H0(cam_T_m2c, centroid)
    torch.testing.assert_close(transform_points(H0, source), model)
    torch.testing.assert_close(H0_to_cam_T_m2c(H0, centroid), cam_T_m2c)
    assert torch.equal(H0[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(5, 4))
    # The rotation of H0 is R^T, so rotation errors are the same in both frames.
    torch.testing.assert_close(H0[:, :3, :3], cam_T_m2c[:, :3, :3].transpose(1, 2))
