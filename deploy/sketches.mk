# `make sketches`: the local generator's contact sheet, docs/sketches.png.
.PHONY: sketches
sketches: deps
	@./deploy/contact-sheet.sh
