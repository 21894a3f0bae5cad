"""Navigation from the images: matches, registration, global alignment, the optimiser, heading recovery."""
