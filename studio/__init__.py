"""studio: the studio simulator (bodies, loose clothing, camera ring, silhouette rendering)."""
