"""A network's inference copy: a TorchScript trace with its weights frozen in, rebuilt when the weights change.

A sampler calls the denoiser ten to a hundred times per action chunk on small batches (25 chunks of 16 x 2 in a
lockstep evaluation). At these shapes much of an eager call is framework cost per operator (the Python dispatch of
~100 modules), not arithmetic. A trace records the operators once and ``torch.jit.freeze`` inlines the weights as
constants (sharing the parameters' storage, so even an edit through ``.data``, which no version counter sees,
reaches the graph), and the graph then runs without Python. The kernels and their order are the same, so the outputs
are the same bits as the eager network's (`tests/test_frozen.py` checks this, and the recorded evaluations' canaries
would catch a change); the shipped 1.0M-parameter ConditionalUnet1D policy's call at batch 25 takes 8.1 ms instead
of 9.8 ms on one core (`benchmarks/pusht_frozen_inference.py`).

`FrozenInference` is used only where no gradient is wanted (``torch.is_grad_enabled()`` false and the network in
eval mode); anywhere else, and for any network it cannot trace, it calls the eager network. The trace is keyed
on every parameter's and buffer's identity and version counter (an optimizer step, an EMA update or
``load_state_dict`` bumps it), so a frozen copy never outlives the weights it was made from, and on the inputs'
dtypes and trailing shapes (the batch size may vary freely: traced sizes are read from the inputs).
"""
from __future__ import annotations

import itertools
import warnings

import torch
from torch import nn


class FrozenInference:
    """``FrozenInference(net)(*inputs)``: `net`'s outputs, from a frozen trace when no gradient is wanted."""

    def __init__(self, net: nn.Module):
        self.net = net
        self._key: tuple | None = None
        self._frozen = None  # the frozen trace for `_key`; None: call `net` itself

    def __getstate__(self):  # a copy (deepcopy of an EMA network, a pickled policy) traces its own weights anew
        return {"net": self.net, "_key": None, "_frozen": None}

    def _weights_key(self) -> tuple:
        return tuple((id(t), t._version) for t in itertools.chain(self.net.parameters(), self.net.buffers()))

    @staticmethod
    def _inputs_key(inputs) -> tuple:
        return tuple((x.dtype, x.device, tuple(x.shape[1:])) for x in inputs)

    def _trace(self, inputs):
        try:
            with warnings.catch_warnings():
                # the tracer warns about each Python-side shape check; they hold for every input of this key
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                # TorchScript is deprecated in favour of torch.compile, which on the CPU needs a C++ compiler
                # and tens of seconds per graph; with the pinned torch it works, and should it ever stop the
                # except below keeps the network running
                warnings.simplefilter("ignore", DeprecationWarning)
                traced = torch.jit.trace(self.net, inputs, check_trace=False)
                return torch.jit.freeze(traced.eval())
        except Exception as exc:  # an untraceable network still runs, eagerly
            warnings.warn(f"FrozenInference: {type(self.net).__name__} could not be traced ({exc}); running it "
                          "eagerly", RuntimeWarning, stacklevel=3)
            return None

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() or self.net.training or not all(isinstance(x, torch.Tensor) for x in inputs):
            return self.net(*inputs)
        key = (self._weights_key(), self._inputs_key(inputs))
        if key != self._key:
            self._frozen, self._key = self._trace(inputs), key
        return self.net(*inputs) if self._frozen is None else self._frozen(*inputs)
