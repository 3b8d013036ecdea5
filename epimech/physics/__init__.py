"""Physics layer: pure UFL functions of tensors and parameters (energy, stress, couplings, kinematics)."""
