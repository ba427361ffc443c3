"""Active appearance models: build (GPA, shape/appearance PCA), fit (project-out inverse compositional), I/O."""
