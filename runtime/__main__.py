"""`python -m fhtp.runtime` is `fhtp-run`."""
from .cli import main

main()
