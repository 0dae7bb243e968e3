"""Lower-level controllers; importing this package registers all of them."""
