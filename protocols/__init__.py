"""Wire formats of the gateway: pure codecs, no sockets, no asyncio, no clock."""
