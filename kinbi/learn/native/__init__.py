"""Hand-written C kernels for the latency-critical inference paths, built on first use
(:mod:`kinbi.learn.native.build`) and called through ctypes; every caller keeps a torch
fallback for machines where they cannot be built."""
