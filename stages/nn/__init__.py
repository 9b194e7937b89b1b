"""The robot/router GNN (``model``, Eq. 2) and its communication graph (``graphs``)."""
