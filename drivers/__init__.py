"""Device drivers: real sensors' own protocols turned into the gateway's frames and messages.

Each driver is a separate process that talks to one device over the
device's documented interface (TCP, serial) and writes what the gateway
reads (``auv_nav.dbc`` frames on CAN, ``auvgw.usbl_ping/1`` on Zenoh), so
the gateway never knows which sensor sits behind a bus. Drivers import
``protocols`` (the codecs) and ``links`` (the buses) only.
"""
