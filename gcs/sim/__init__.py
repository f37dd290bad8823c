"""The simulated vehicle: plant, onboard firmware loop and the paper's scenarios."""
