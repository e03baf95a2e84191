"""Commented example config files (installed as markercli.examples for `markercli init`)."""
