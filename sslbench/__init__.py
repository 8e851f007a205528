"""sslbench: benchmark semi-supervised learning for online robotic grasp learning."""

__version__ = "0.1.0"
