"""Joint-space control in the estimated joint space (paper section 5's PD, and PID)."""
