"""ConvSAC network and its deterministic grasp policy (contract in docs/architecture.md)."""

from sslbench.model.checkpoint import Policy, build_model, load_policy, model_payload, read_checkpoint
from sslbench.model.convsac import ConvSAC, at_pixels

__all__ = ["ConvSAC", "Policy", "at_pixels", "build_model", "load_policy", "model_payload", "read_checkpoint"]
