"""Run layer: the shared time loop, the 2D and uniform runs, step control, checkpoints, output, sweeps."""
