"""Exporters: MJCF, USD and OBJ, all written from one Scene."""
