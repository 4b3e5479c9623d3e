"""service.schemas (see DESIGN section 6)."""
