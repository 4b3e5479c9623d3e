"""service.jobs (see DESIGN section 6)."""
