"""The field checks of checkpoint validation (agents/checkpoint_fields.py, agents/checkpoint_check.py), one
call each: a value a genuine run can hold is accepted (up to the edge of its range), one past it refused in
one line naming the field. The end-to-end resumes are in test_checkpoint.py and test_checkpoint_fuzz.py."""

import numpy as np
import pytest
import torch

from skyharvest.agents.checkpoint_check import check_data
from skyharvest.agents.checkpoint_fields import Bad, rng_state, tensor_like
from skyharvest.errors import SkyharvestError


def test_pcg64_state_accepted_up_to_the_largest_128_bit_value():
    """A PCG64 state and increment are any 128-bit unsigned integers: 2**128 - 1 is legal (numpy takes it and
    reads it back), 2**128 is not."""
    # catches: checkpoint_fields.py `integer(v["state"][k], ..., 0, 2**128 - 1)` -> `2**128 - 2`
    top = 2**128 - 1
    v = {"bit_generator": "PCG64", "state": {"state": top, "inc": top}, "has_uint32": 1, "uinteger": 2**32 - 1}
    scratch = np.random.PCG64()
    scratch.state = v  # numpy's own verdict: a valid state
    assert scratch.state == v
    assert rng_state(v, "runner.rng", np.random.PCG64(3)) == v
    for k in ("state", "inc"):
        over = {**v, "state": {**v["state"], k: top + 1}}
        with pytest.raises(Bad, match=rf"^runner\.rng\.state\.{k}: value {top + 1} outside 0\.\.{top}$"):
            rng_state(over, "runner.rng", np.random.PCG64(3))


def test_tensor_like_hands_back_the_checked_tensor():
    """tensor_like returns the tensor it accepted (its docstring: "a tensor of ref's dtype and shape")."""
    # catches: checkpoint_fields.py tensor_like `return v` -> `return None`
    ref = torch.zeros(2, 3)
    v = torch.arange(6.0).reshape(2, 3)
    assert tensor_like(v, "agent.q.w", ref) is v
    with pytest.raises(Bad, match=r"^agent\.q\.w: a torch\.float64 tensor of shape \(2, 3\), expected torch\.float32"):
        tensor_like(v.double(), "agent.q.w", ref)


def test_integer_and_bool_tensors_are_data_not_real_numbers_to_bound():
    """Only floating tensors are checked for finite values within the bound: a bool or an integer tensor (allowed
    dtypes) is accepted whatever it holds, while a float tensor with a NaN is refused naming the field."""
    # catches: checkpoint_check.py `if t.dtype.is_floating_point and t.numel():` -> `or` (abs() of a bool tensor
    # raises NotImplementedError: a traceback instead of a resume)
    check_data({"mask": torch.tensor([True, False]), "count": torch.tensor([2**62, -2**63], dtype=torch.int64),
                "small": torch.tensor([255], dtype=torch.uint8), "none": torch.zeros(0)}, "ck.pt")
    with pytest.raises(SkyharvestError, match=r"^ck\.pt: w\[1\]: value nan is not a finite number"):
        check_data({"w": [torch.ones(1), torch.tensor([1.0, float("nan")])]}, "ck.pt")
