"""Rig configs, sample materials and sampling schemes shipped with btfrig.

This directory is installed as the package data of ``btfrig._configs``; read it through
:mod:`btfrig.resources`, never by a path relative to the source tree.
"""
