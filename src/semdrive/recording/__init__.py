"""Drive360-layout recordings: writing embedded ones and reading real or embedded ones."""
