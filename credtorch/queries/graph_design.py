"""A design space of street environments that look like real streets: the latent space of the street
graph VAE (:mod:`credtorch.nn.graph_vae`).

``theta`` is a latent vector ``z`` in the box ``[-box, box]^L``; it decodes (float64, deterministically)
to a two-way street network of 6-12 nodes with the topology, street lengths and speeds of pieces of a real
city and *node* elevations, so that an edge ``u -> v`` changes elevation by ``elev[v] - elev[u]`` and every
loop's elevation change is 0 (:class:`credtorch.envs.design_space.StreetDesignSpace` draws each street's
change independently, so its loops can climb without end). Start: decoded node 0 (the centre of the
pieces the VAE was trained on); goal: the node farthest from it in hops; the decoder's repair makes the
goal reachable (:mod:`credtorch.nn.graph_vae`).

Feature scale. Every decoded map is compiled with one fixed scale, the checkpoint's
``GraphVAEConfig.feature_scale``: the mean raw features (metres, seconds, metres of ascent) of an edge
of the training pieces divided by :data:`credtorch.envs.street.TRAINING_FEATURE_UNIT`, so that the family
of decoded maps is, on average, on the scale the planner sees on the 3 x 3 training network (edge means 3,
3.5, 3; ``StreetGrid.to_mdp`` uses :data:`~credtorch.envs.street.TRAINING_FEATURE_SCALE` for the same
reason). A per-map scale (:func:`credtorch.envs.street.map_feature_scale`, what a real map gets) would
undo what the design chose: a map decoded with longer streets or steeper hills would be normalised back
to the same mean, and a nearly flat map's few centimetres of ascent would be blown up to a mean of 3.
With the family scale, a steeper decoded map has larger ascent features, as it should.

Default box: ``[-2, 2]^8``; see :data:`DEFAULT_BOX`.
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch

from credtorch.envs.mdp import TabularMDP
from credtorch.envs.street import StreetMap
from credtorch.nn.graph_vae import DEFAULT_CHECKPOINT, GraphVAE, load_graph_vae
from credtorch.queries.design import LatentBoxSpace
from credtorch.safeio import state_sha256

#: Half-width of the latent box. Measured on the shipped checkpoint (1,000 maps each; prior ``N(0, I)``:
#: mean edge length 13.5 m, relief 0.63 m, 1.30 loops per map): uniform in ``[-2, 2]^8`` gives 14.7 m,
#: 0.79 m, 1.31 loops, close to the prior's maps; ``[-2.5, 2.5]^8`` (the grid VAE's box) 17.6 m, 1.11 m,
#: 1.41 loops, and ``[-3, 3]^8`` 20.8 m, 1.38 m: most of a wider 8-D box lies outside the prior's typical
#: set, where the decoder extrapolates.
DEFAULT_BOX = 2.0


class StreetLatentDesignSpace(LatentBoxSpace):
    """A box ``[-box, box]^L`` of the street graph VAE's latent space (module docstring).

    ``environments(theta)`` with ``theta`` ``[n, L]`` returns ``n`` street MDPs (``meta["domain"] ==
    "street"``, ``meta["latent"]`` the row of ``theta``); the same ``theta`` gives the same maps.
    ``source()`` says what the maps depend on besides ``theta`` (the decoder's weights, the feature scale).
    """

    name = "street_graph_vae_latent"

    def __init__(self, vae: GraphVAE, box: float = DEFAULT_BOX) -> None:
        super().__init__(vae.config.latent_dim, box,
                         {"vae_sha256": state_sha256(vae), "model": vae.config.to_dict()})
        # decoded in float64: whether an edge exists must not turn on float32 kernels
        self.vae = copy.deepcopy(vae).double().eval()
        self.feature_scale = tuple(float(x) for x in vae.config.feature_scale)

    def environments(self, theta: torch.Tensor) -> list[TabularMDP]:
        """The street MDP of each row of ``theta`` ``[n, L]``."""
        theta = torch.as_tensor(theta, dtype=torch.float64)
        if theta.dim() != 2 or theta.shape[1] != self.dim:
            raise ValueError(f"theta must have shape [n, {self.dim}], got {tuple(theta.shape)}")
        out = []
        for i, street in enumerate(self.vae.decode_streets(theta)):
            name = f"designed_street_{i}"
            mdp = StreetMap(name, street.to_graph(name), start=0, goal=street.goal).to_mdp(
                feature_scale=self.feature_scale)
            mdp.meta["domain"] = "street"
            mdp.meta["design_space"] = "street_latent"
            mdp.meta["latent"] = theta[i].tolist()
            out.append(mdp)
        return out


def load_street_latent_space(directory: str | Path = DEFAULT_CHECKPOINT,
                             box: float = DEFAULT_BOX) -> StreetLatentDesignSpace:
    """The design space of the checkpoint in ``directory`` (default: the shipped ``checkpoints/graph_vae``);
    a missing or bad checkpoint is a :class:`credtorch.errors.CredError`."""
    return StreetLatentDesignSpace(load_graph_vae(directory), box)
