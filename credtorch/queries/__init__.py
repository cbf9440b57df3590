"""Query selection: mutual information (Eq. 2) and, in later modules, the query generators."""

from credtorch.queries.information import (best_pair, binary_entropy, information_gain, most_informative,
                                           pair_indices)

__all__ = ["best_pair", "binary_entropy", "information_gain", "most_informative", "pair_indices"]
