"""Shipped configs (YAML package data), installed as ``springgraph.configs``; see :mod:`springgraph.resources`."""
