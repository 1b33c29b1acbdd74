"""The 2D detector backends (`perception.detection.BACKENDS` names them; each is imported only
when the config chooses it, so torch is loaded only for a TorchScript model)."""
