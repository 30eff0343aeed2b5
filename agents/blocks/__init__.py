"""The paper's building blocks, each one compiled kernel: the reduced-order ESOs (RESO), the
second-order command filters (with their saturation-aware variant), the error compensation, the
fuzzy approximator of AFCFC, and the observers that estimate the state from encoders."""
