"""What every mtlplan process agrees on: the MTL language, geometry, scenarios, wire format."""
