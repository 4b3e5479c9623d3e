"""HTTP routes: thin functions over the typed core."""
