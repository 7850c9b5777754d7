"""Version of the data the generator produces: bump whenever generated arrays would change."""
GENERATOR_VERSION = "1.2"  # 1.2: the true robot differs from the declared one within tolerance
