"""SSL-ConvSAC pseudo-labeling: thresholds (FixMatch, FlexMatch, FreeMatch), lower bound,
contextual curriculum, top-k and soft weighting. See docs/method.md."""

from sslbench.ssl.labeler import PseudoLabeler, build_pseudo_labeler
from sslbench.ssl.thresholds import confidence, pseudo_labels, two_class

__all__ = ["PseudoLabeler", "build_pseudo_labeler", "confidence", "pseudo_labels", "two_class"]
