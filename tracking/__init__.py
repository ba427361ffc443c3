"""Layer 3: AAM build and fitting, face detection, the sequential tracker, annotation sets. No Qt."""
