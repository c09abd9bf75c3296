"""The grader of notebook 05 accepts correct answers, refuses the library's own functions and
rejects wrong ones."""

import torch

from minireg.exercises import ex05_dcp
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.nets import common
from minireg.nets.dcp import EdgeConv


def _batched_rows(values, idx):  # values[b, idx[b, i, j]] by advanced indexing
    return values[torch.arange(values.shape[0])[:, None, None], idx]


def _edgeconv_max(theta_x, phi_x, idx):
    return _batched_rows(theta_x, idx).amax(dim=2) - theta_x + phi_x


def _edgeconv_max_torch_gather(theta_x, phi_x, idx):
    B, N, k = idx.shape
    rows = torch.gather(theta_x, 1, idx.reshape(B, N * k, 1).expand(-1, -1, theta_x.shape[-1]))
    return rows.view(B, N, k, -1).max(dim=2).values - theta_x + phi_x


def _edgeconv_max_loop(theta_x, phi_x, idx):
    out = torch.empty_like(phi_x)
    for b in range(idx.shape[0]):
        for i in range(idx.shape[1]):
            out[b, i] = theta_x[b, idx[b, i]].amax(dim=0) - theta_x[b, i] + phi_x[b, i]
    return out


def test_ex05_1_accepts_correct_answers(capsys):
    assert ex05_dcp.check_edgeconv_max(_edgeconv_max)
    assert ex05_dcp.check_edgeconv_max(_edgeconv_max_torch_gather)
    assert ex05_dcp.check_edgeconv_max(_edgeconv_max_loop)
    assert capsys.readouterr().out.count("PASSED") >= 3


def test_ex05_1_refuses_the_library(capsys):
    _refuses(ex05_dcp.check_edgeconv_max, lambda t, p, idx: common.neighbour_max(t, idx) - t + p,
             "minireg.nets.common.neighbour_max", capsys)
    _refuses(ex05_dcp.check_edgeconv_max,
             lambda t, p, idx: common.gather(t, idx).amax(dim=2) - t + p,
             "minireg.nets.common.gather", capsys)

    def via_dcp_module(t, p, idx):  # the name minireg.nets.dcp imported
        from minireg.nets import dcp
        return dcp.neighbour_max(t, idx) - t + p

    _refuses(ex05_dcp.check_edgeconv_max, via_dcp_module, "minireg.nets.common.neighbour_max",
             capsys)


def test_ex05_1_reference_is_the_library_edgeconv():
    """Before its LayerNorm and LeakyReLU, minireg's EdgeConv computes what the grader expects."""
    torch.manual_seed(0)
    conv = EdgeConv(3, 8).double()
    x = torch.randn(2, 30, 3, dtype=torch.float64)
    idx = common.knn(x, 6)
    h = ex05_dcp._edges_reference(x, conv.theta.weight, conv.phi(x), idx)
    torch.testing.assert_close(torch.nn.functional.leaky_relu(conv.norm(h), 0.2), conv(x, idx))


def test_ex05_1_rejects_wrong_answers(capsys):
    def no_centre(t, p, idx):  # max_j Theta x_j + Phi x_i: forgets - Theta x_i
        return _batched_rows(t, idx).amax(dim=2) + p

    def first_cloud_only(t, p, idx):  # every batch element indexes batch element 0
        return t[0][idx].amax(dim=2) - t + p

    def mean_pool(t, p, idx):
        return _batched_rows(t, idx).mean(dim=2) - t + p

    def edges_unpooled(t, p, idx):  # (B, N, k, C): the max is missing
        return _batched_rows(t, idx) - t[:, :, None] + p[:, :, None]

    assert "subtract theta_x of i" in _rejects(ex05_dcp.check_edgeconv_max, no_centre, capsys)
    assert "own points" in _rejects(ex05_dcp.check_edgeconv_max, first_cloud_only, capsys)
    _rejects(ex05_dcp.check_edgeconv_max, mean_pool, capsys)
    assert "expected shape" in _rejects(ex05_dcp.check_edgeconv_max, edges_unpooled, capsys)
    _rejects(ex05_dcp.check_edgeconv_max, lambda t, p, idx: (t + p).tolist(), capsys)
