"""dtrepro: a simulation reproduction of the digital-twin-driven AUV swarm paper (Yan et al.)."""

__version__ = "0.1.0"
