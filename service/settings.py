"""service.settings (see DESIGN section 6)."""
