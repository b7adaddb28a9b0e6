"""The zenoh localization service."""
