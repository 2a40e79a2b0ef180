"""Demonstration datasets: recording, crash-safe HDF5 storage, collection, replay."""
