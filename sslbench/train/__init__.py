"""ConvSAC / SSL-ConvSAC training: config, losses, the training step, the loop, evaluation, pretraining."""

from sslbench.train.config import TrainConfig


def train(cfg: TrainConfig, out_dir, progress: bool = True, cache_dir=None) -> dict:
    """Train one run into ``out_dir`` (see :func:`sslbench.train.loop.train`)."""
    from sslbench.train.loop import train as _train

    return _train(cfg, out_dir, progress, cache_dir=cache_dir)


__all__ = ["TrainConfig", "train"]
