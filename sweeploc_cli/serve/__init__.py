"""`sweeploc serve`: the locate API over HTTP and the phone web page (docs/serve.md)."""
