"""Mode catalog data (installed as corruptkit.catalog_data)."""
