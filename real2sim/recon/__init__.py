"""Reconstruction backends behind one interface (`base.Reconstructor`), chosen by `registry.get_reconstructor`."""
