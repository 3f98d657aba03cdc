"""Schema files (USD API schema, JSON Schemas) shipped inside the package (see ``kirikomi_assets.package_files``)."""
