"""Sequence models (all many-to-many bidirectional LSTMs): BLSTM regressor, CVAE, forked joint model."""
