"""Layer 5 GUI: PySide6 + pyqtgraph. The only package that imports Qt."""
