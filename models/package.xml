<?xml version="1.0"?>
<package format="2">
  <name>wbil</name>
  <version>0.1.0</version>
  <description>wbil robot (JAXON-like humanoid with MSL-like hands) and task object models, written from published figures.</description>
  <maintainer email="wbil@example.org">wbil</maintainer>
  <license>BSD-3-Clause</license>
</package>
