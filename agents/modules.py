"""``TensorDictModule`` as every perception module uses it: outputs written straight into the tensordict.

tensordict 0.14.3's ``TensorDictModule`` passes every output through ``TensorDict.from_any``,
which for a plain tensor asks ``importlib.util.find_spec("pandas")`` each time, a cost on every
call of a perception pipeline. Plain tensors need no conversion: this subclass sets them
directly and leaves anything else to the parent.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey


class DirectTensorDictModule(TensorDictModule):
    """A ``TensorDictModule`` that writes plain-tensor outputs without ``TensorDict.from_any``."""

    def _write_to_tensordict(
        self,
        tensordict: TensorDictBase,
        tensors: Sequence[torch.Tensor],
        tensordict_out: TensorDictBase | None = None,
        out_keys: Iterable[NestedKey] | None = None,
    ) -> TensorDictBase:
        keys = list(self.out_keys_source if out_keys is None else out_keys)
        if tensordict_out is not None or self.inplace is not True or len(keys) != len(tensors):
            return super()._write_to_tensordict(tensordict, tensors, tensordict_out, out_keys)
        if not all(isinstance(t, torch.Tensor) for t in tensors):
            return super()._write_to_tensordict(tensordict, tensors, tensordict_out, out_keys)
        for key, tensor in zip(keys, tensors, strict=True):
            if key != "_":
                tensordict.set(key, tensor)
        return tensordict
