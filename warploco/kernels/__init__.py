"""Pure Warp kernels, one file per stage, each with a public launcher (DESIGN.md)."""
