"""vmc-braid: grow braided modular structures under the Vascular Morphogenesis Controller."""

__version__ = "0.1.0"
