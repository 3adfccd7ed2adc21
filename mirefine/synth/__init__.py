"""Generators of data, which render: path-traced training crops, synthetic multi-view scenarios with
network-like errors, ground-truth renders of BOP scenes, background photographs."""
