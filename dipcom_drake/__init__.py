"""dipcom_drake: diffusion policies for compliant contact-rich manipulation, in Drake."""

__version__ = "0.1.0"
