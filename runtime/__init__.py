"""runtime"""
__version__="0"
