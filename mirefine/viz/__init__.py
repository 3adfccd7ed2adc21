"""Pictures: outlines of rendered poses over images, and plots."""
