"""Control: constraint rows, the fixed-shape QP, one controller step, docking, trajectories."""
