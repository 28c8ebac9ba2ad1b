from carmnav.cli import main

main()
