"""Command-line interface: ``guide <verb>``; each verb is a thin module over the library."""
