"""A small convolutional VAE over terrain maps, whose latent space environment design searches.

The paper (Sec. V-A) compresses the 225 cells of a 15 x 15 GridWorld into a low-dimensional latent space
``Z`` with a VAE, so that Bayesian optimisation searches ``Z`` rather than the cells; a latent ``z``
decodes to per-cell terrain logits, and their argmax is the map. The shipped checkpoint
(:data:`DEFAULT_CHECKPOINT`) is trained by ``train/train_grid_vae.py`` on maps from
:mod:`credtorch.envs.terrain_generator`.

Checkpoint format (a directory): ``model.pt``, the :class:`GridVAE` ``state_dict`` written by
:func:`torch.save` (read with ``weights_only=True``, so loading runs no pickled code), and ``config.json``,
``{"format": FORMAT, "model": <GridVAEConfig fields>, ...}`` plus whatever the writer adds (the training
script adds its arguments and held-out metrics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from credtorch.checkpoints import checkpoint_dir
from credtorch.safeio import JsonConfig, load_network, read_network_config, save_network


#: Where the shipped checkpoint lives (``<checkpoints>/grid_vae``, :mod:`credtorch.checkpoints`; read at
#: import); if it is absent, :func:`load_grid_vae` says so.
DEFAULT_CHECKPOINT: Path = checkpoint_dir("grid_vae", check=False)
#: ``config.json["format"]`` of checkpoints this module writes and reads.
FORMAT = "credtorch.grid_vae/1"


@dataclass(frozen=True)
class GridVAEConfig(JsonConfig):
    """Sizes of a :class:`GridVAE`.

    The defaults are the shipped model's (219,598 parameters, 0.9 MB); ``latent_dim = 5`` as the paper's
    authors used. Trained by ``train/train_grid_vae.py`` (20,000 generated maps, 20 epochs, about 12 min on
    one CPU thread), it reconstructs 0.83 of the cells of held-out generated maps (majority class: 0.35;
    sand and grass 0.94, gravel 0.64, brick 0.56).

    Attributes:
        height, width: map shape ``H, W``.
        num_terrains: number of terrain classes ``T`` (4: brick, gravel, sand, grass).
        latent_dim: ``L``, dimension of ``z``.
        channels: encoder convolution widths at full, 1/2 and 1/4 resolution.
        hidden: width of the encoder's fully connected layer.
        decoder_channels: width of the decoder's full-resolution convolutions.
        decoder_layers: number of 3x3 convolutions in the decoder.
    """

    height: int = 15
    width: int = 15
    num_terrains: int = 4
    latent_dim: int = 5
    channels: tuple[int, int, int] = (32, 64, 64)
    hidden: int = 128
    decoder_channels: int = 32
    decoder_layers: int = 4

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if len(self.channels) != 3:
            raise ValueError(f"channels needs 3 widths (full, 1/2, 1/4 resolution), got {self.channels}")
        for name in ("height", "width", "num_terrains", "latent_dim", "hidden", "decoder_channels",
                     "decoder_layers"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GridVAEConfig.{name} must be positive, got {getattr(self, name)}")
        if min(self.channels) < 1:
            raise ValueError(f"channels must be positive, got {self.channels}")



class GridVAE(nn.Module):
    """VAE between one-hot terrain maps and a Gaussian latent ``z``, with coordinates on both sides.

    Thin roads and tracks at random positions are what a plain convolutional VAE fails to encode (its
    latent collapses to the smooth grass/sand layout and no brick is ever decoded), because mapping
    "where a line is" to and from numbers is hard for translation-invariant convolutions. So:

    - Encoder (CoordConv, Liu et al. 2018): the one-hot map with two channels of cell coordinates in
      ``[-1, 1]`` appended, a 3x3 conv at full resolution, two stride-2 3x3 convs (``15 -> 8 -> 4``), a
      fully connected layer of ``hidden`` units and a linear head to ``(mu, logvar)``.
    - Decoder (spatial broadcast decoder, Watters et al. 2019): ``z`` is copied to every cell, the two
      coordinate channels are appended, and ``decoder_layers`` 3x3 convs of ``decoder_channels`` at full
      resolution and a 1x1 conv give per-cell terrain logits.

    ReLU between layers; ``logvar`` is clamped to ``[-12, 8]`` so that ``exp`` stays finite.

    Shapes:
        - ``x_onehot``: ``[B, T, H, W]`` float, one-hot over terrains ``T``.
        - ``terrain``: ``[B, H, W]`` long, terrain indices.
        - ``mu``, ``logvar``, ``z``: ``[B, L]``.
        - ``logits``: ``[B, T, H, W]``.
    """

    def __init__(self, config: GridVAEConfig = GridVAEConfig()) -> None:
        super().__init__()
        self.config = c = config
        c0, c1, c2 = c.channels
        H, W = c.height, c.width
        rows = torch.linspace(-1.0, 1.0, H)[:, None].expand(H, W)
        cols = torch.linspace(-1.0, 1.0, W)[None, :].expand(H, W)
        # not saved in the state_dict: a function of the config
        self.register_buffer("coords", torch.stack([rows, cols])[None].clone(), persistent=False)  # [1, 2, H, W]
        h4, w4 = math.ceil(math.ceil(H / 2) / 2), math.ceil(math.ceil(W / 2) / 2)  # after two stride-2 convs
        self.encoder = nn.Sequential(
            nn.Conv2d(c.num_terrains + 2, c0, 3, padding=1), nn.ReLU(),
            nn.Conv2d(c0, c1, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(),
            nn.Linear(c2 * h4 * w4, c.hidden), nn.ReLU(),
            nn.Linear(c.hidden, 2 * c.latent_dim),
        )
        layers: list[nn.Module] = []
        width_in = c.latent_dim + 2
        for _ in range(c.decoder_layers):
            layers += [nn.Conv2d(width_in, c.decoder_channels, 3, padding=1), nn.ReLU()]
            width_in = c.decoder_channels
        layers.append(nn.Conv2d(width_in, c.num_terrains, 1))
        self.decoder = nn.Sequential(*layers)

    def _with_coords(self, x: Tensor) -> Tensor:
        """``[B, C, H, W]`` -> ``[B, C + 2, H, W]``, the row and column coordinate channels appended."""
        return torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1)], dim=1)

    # -- the VAE ---------------------------------------------------------------------------------------
    def encode(self, x_onehot: Tensor) -> tuple[Tensor, Tensor]:
        """``[B, T, H, W]`` one-hot -> ``(mu, logvar)``, each ``[B, L]``."""
        mu, logvar = self.encoder(self._with_coords(x_onehot)).chunk(2, dim=1)  # [B, L] each
        return mu, logvar.clamp(-12.0, 8.0)

    def decode(self, z: Tensor, shape: tuple[int, int] | None = None) -> Tensor:
        """``z`` ``[B, L]`` -> terrain logits ``[B, T, H, W]``; ``shape`` ``(H, W)``: another map size than
        the training one (the spatial-broadcast decoder is convolutional over a coordinate grid spanning
        ``[-1, 1]`` either way, so a latent vector decodes to the same layout at any resolution)."""
        H, W = shape or (self.config.height, self.config.width)
        tiled = z[:, :, None, None].expand(-1, -1, H, W)  # [B, L, H, W]
        if (H, W) == (self.config.height, self.config.width):
            return self.decoder(self._with_coords(tiled))  # [B, T, H, W]
        rows = torch.linspace(-1.0, 1.0, H, dtype=z.dtype)[:, None].expand(H, W)
        cols = torch.linspace(-1.0, 1.0, W, dtype=z.dtype)[None, :].expand(H, W)
        coords = torch.stack([rows, cols])[None].expand(z.shape[0], -1, -1, -1)
        return self.decoder(torch.cat([tiled, coords], dim=1))

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Encode, sample ``z = mu + sigma * eps`` in training mode (``z = mu`` in eval mode), decode.

        ``x`` is a one-hot ``[B, T, H, W]`` float map or a ``[B, H, W]`` long terrain map.
        Returns ``(logits [B, T, H, W], mu [B, L], logvar [B, L])``.
        """
        if x.dtype == torch.long:
            x = self.one_hot(x)
        mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if self.training else mu
        return self.decode(z), mu, logvar

    @torch.no_grad()
    def decode_terrain(self, z: Tensor, shape: tuple[int, int] | None = None) -> Tensor:
        """``z`` ``[B, L]`` -> most likely terrain per cell ``[B, H, W]`` long (argmax of the logits);
        ``shape``: as :meth:`decode`."""
        return self.decode(z, shape).argmax(dim=1)

    def one_hot(self, terrain: Tensor) -> Tensor:
        """``[B, H, W]`` long -> ``[B, T, H, W]`` float (the encoder's input)."""
        T = self.config.num_terrains
        return nn.functional.one_hot(terrain, T).permute(0, 3, 1, 2).to(self.coords.dtype)


# -- checkpoints ---------------------------------------------------------------------------------------
def save_grid_vae(vae: GridVAE, directory: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``model.pt`` (state_dict) and ``config.json`` (config plus ``extra``) into ``directory``."""
    return save_network(vae, directory, FORMAT, extra)


def read_grid_vae_config(directory: str | Path = DEFAULT_CHECKPOINT) -> dict[str, Any]:
    """The parsed ``config.json`` of a checkpoint directory (a :class:`CredError` if missing/invalid)."""
    return read_network_config(directory, FORMAT, "grid VAE", "train one with train/train_grid_vae.py")


def load_grid_vae(directory: str | Path = DEFAULT_CHECKPOINT) -> GridVAE:
    """Load a checkpoint directory (``config.json`` + ``model.pt``) into a :class:`GridVAE` in eval mode.

    The weights are read with ``torch.load(weights_only=True)``. A missing, corrupt or mismatched
    checkpoint is a :class:`CredError` naming the file.
    """

    vae, _ = load_network(directory, FORMAT, "grid VAE", GridVAEConfig.from_dict, GridVAE,
                          "train one with train/train_grid_vae.py")
    return vae

