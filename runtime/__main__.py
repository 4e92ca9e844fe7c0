"""`python -m fhtp.runtime` is `fhtp-run`."""
from .launch import main

main()
