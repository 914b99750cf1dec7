"""PNG files as every figure of ours writes them."""

# Matplotlib writes only a "Software" text chunk into a PNG (its version): drop it, so a
# figure's bytes do not depend on the matplotlib installed.
PNG_METADATA = {"Software": None}
