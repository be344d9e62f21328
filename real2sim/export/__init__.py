"""Exporters: MJCF and USD, both written from one Scene."""
