"""Imitation learning of the GNN: datasets (``dataset``), supervised training (``train``, Eq. 3),
DAgger (``dagger``, Algorithm 3), validation and the training log."""
