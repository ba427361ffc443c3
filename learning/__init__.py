"""Layer 4: speech features, corpus, windowed datasets, models, training, metrics. No Qt."""
