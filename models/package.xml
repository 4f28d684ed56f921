<?xml version="1.0"?>
<!-- Lets Drake's PackageMap resolve package://barrierless/<file> to this folder. -->
<package format="2">
  <name>barrierless</name>
  <version>0.1.0</version>
  <description>Model files (UR3, 2F-85-like gripper, table, floor, cell directives) of the barrierless SSM cell.</description>
  <maintainer email="barrierless@example.com">barrierless</maintainer>
  <license>BSD-3-Clause</license>
</package>
