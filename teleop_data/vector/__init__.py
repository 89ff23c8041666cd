"""Pieces of the batched environment (:mod:`teleop_data.vec_env`)."""
