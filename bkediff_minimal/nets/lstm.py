"""LSTM forecaster: the finite-dimensional baseline of the CONWIP experiments.

A past window of queue snapshots (B, past, input_dim) is encoded by a stacked LSTM; a linear head maps the last
hidden state to the whole forecast (B, horizon, output_dim) at once (a direct multi-step forecaster, so no error
feeds back through an autoregressive rollout). For the paper's line: past = 8 snapshots of 6 queues, horizon 16.
"""
from __future__ import annotations

import torch
from torch import nn


class LSTMForecaster(nn.Module):
    """Map a past window (B, past, input_dim) to a forecast (B, horizon, output_dim).

    Parameters
    ----------
    input_dim
        channels of the past window (6 queues).
    hidden
        LSTM hidden size.
    horizon
        number of future steps predicted (16).
    output_dim
        channels of the forecast (default: input_dim).
    num_layers
        stacked LSTM layers.
    dropout
        dropout between LSTM layers (only used when num_layers > 1).
    """

    def __init__(self, input_dim: int, hidden: int = 128, horizon: int = 16, output_dim: int | None = None,
                 num_layers: int = 2, dropout: float = 0.0):
        super().__init__()
        for name, v in (("input_dim", input_dim), ("hidden", hidden), ("horizon", horizon), ("num_layers", num_layers)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout!r}")
        self.input_dim, self.hidden, self.horizon = int(input_dim), int(hidden), int(horizon)
        self.output_dim = int(output_dim) if output_dim is not None else self.input_dim
        self.lstm = nn.LSTM(self.input_dim, self.hidden, num_layers=int(num_layers), batch_first=True,
                            dropout=dropout if num_layers > 1 else 0.0)
        self.head = nn.Linear(self.hidden, self.horizon * self.output_dim)

    def forward(self, past: torch.Tensor) -> torch.Tensor:
        if past.ndim != 3 or past.shape[-1] != self.input_dim:
            raise ValueError(f"past must have shape (B, past_len, input_dim={self.input_dim}), got {tuple(past.shape)}")
        out, _ = self.lstm(past)
        return self.head(out[:, -1]).view(past.shape[0], self.horizon, self.output_dim)
