"""Schema files (USD API schema, JSON Schemas) shipped inside the package."""
