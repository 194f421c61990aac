"""The paper's vehicles: plants, weights, nominal parameters (plain data and pure models)."""
