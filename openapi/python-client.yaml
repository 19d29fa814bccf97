# openapi-python-client settings for `openapi/openapi.yaml` (see docs/client.md, "Generating a client").
# The generator reads JSON, form and octet-stream bodies only: the other media types of the
# contract are read and sent as what they are underneath (text, or bytes).
content_type_overrides:
  text/csv: application/octet-stream
  image/svg+xml: text/plain
  application/yaml: text/plain
