"""The I/O boundary: AD/DA card API, codecs, channel map and scaling, wire protocol, backends."""
