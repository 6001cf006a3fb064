import torch
from torch._dynamo.utils import counters

from oceandiv.compiling import RECOMPILE_LIMIT, compile_step


def test_compile_step_keeps_compiling_past_dynamos_default_recompile_limit():
    """The experiments step envs of many batch sizes in one process; with dynamo's default limit (8
    graphs per function) the ninth size ran eager from then on, silently, and a stage's numbers
    depended on what had run before it."""

    def scaled_sum(x):
        return (x * 2.0 + 1.0).sum(-1)

    fn = compile_step(scaled_sum)
    assert torch._dynamo.config.recompile_limit >= RECOMPILE_LIMIT > 8
    graphs = counters["stats"]["unique_graphs"]
    for n in range(1, 10):  # nine batch shapes, one more than the default allows (dynamic=False)
        x = torch.arange(3.0 * n).reshape(n, 3)
        torch.testing.assert_close(fn(x), scaled_sum(x))
    assert counters["stats"]["unique_graphs"] - graphs == 9
